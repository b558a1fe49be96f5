"""`phenorig`: the one command line of the rig, the console and the analysis.

Commands are looked up in a table of `module:function` names and imported only
when run, so `phenorig analyze` on a laptop never loads the rig's drivers, and
the host package depends on the others only through this table.
"""

from __future__ import annotations

import argparse
import importlib
import os
import select
import sys

from protocol.errors import UserError

# name -> (module:function, help); arguments in _add_arguments
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("host.demo:main", "scan a simulated plant on the built-in rig, analyse it, print traits beside truth"),
    "scan": ("device.acquisition.scan:main", "one acquisition session on the configured rig (real or simulated)"),
    "analyze": ("analysis.pipeline:main", "traits of one log: traits.csv, truth.csv, cloud.ply, analysis.rrd"),
    "doctor": ("device.rig.doctor:main", "check every configured device: present, version, answering"),
    "info": ("device.logtools:info_main", "summarise a log: topics, counts, rates, pairs, drops, faults, duration"),
    "recover": ("device.logtools:recover_main", "rescue what a crash left of a log into a new, complete one"),
    "logger": ("device.logger:main", "the headless rig logger: runs sessions on command from the console"),
    "console": ("host.console:main", "the operator console: a web page that controls a rig's logger and shows its health"),
    "view": ("host.view:main", "open a recorded log in the rerun viewer with the console's layout"),
    "calibrate": ("analysis.calibrate:main", "stereo calibration from chessboard pairs (a log or image folders)"),
    "import": ("analysis.importer:main", "turn existing image pairs into a log that everything downstream reads"),
    "export": ("analysis.export:main", "a log's pairs as PNG images, calibration.json and pairs.csv"),
    "disparity": ("analysis.disparity.cli:main", "disparity of a rectified pair: float32 pixels, NaN where invalid"),
    "segment": ("analysis.segment_cli:main", "plant mask of each image (PNG, 255 plant) by a kind's segmenter"),
    "batch": ("analysis.batch:main", "reprocess many logs in parallel, resumable, into one results table"),
}


# The extra that installs each optional module (pyproject.toml), for the error a missing one gets.
EXTRA_OF_MODULE = {
    "serial": "rig", "hid": "rig", "smbus2": "rig", "can": "rig", "cantools": "rig", "usb": "rig",
    "libusb_package": "rig", "websockets": "rig",
    "embreex": "sim",
    "scipy": "analysis", "sklearn": "analysis", "threadpoolctl": "analysis", "rerun": "analysis",
    "pyarrow": "analysis", "matplotlib": "analysis", "tqdm": "analysis", "onnxruntime": "analysis",
    "aiohttp": "console",
    "distributed": "cluster", "dask": "cluster",
}


def _add_arguments(name: str, p: argparse.ArgumentParser) -> None:
    if name == "demo":
        p.add_argument("--out", default="demo-out", help="output folder (default: demo-out)")
        p.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
        p.add_argument("--views", type=int, default=None, help="turntable views (default: the config's 8)")
        p.add_argument("--size", default=None, help="image size WxH (default 1280x1024)")
    elif name == "scan":
        p.add_argument("--config", required=True, help="rig configuration (TOML)")
        p.add_argument("--out", required=True, help="MCAP log to write")
        p.add_argument("--force", action="store_true", help="replace an existing log")
    elif name == "doctor":
        p.add_argument("--config", required=True, help="rig configuration (TOML)")
    elif name == "info":
        p.add_argument("log", help="MCAP log")
    elif name == "recover":
        p.add_argument("input", help="truncated or damaged MCAP log")
        p.add_argument("output", help="new MCAP log to write")
        p.add_argument("--force", action="store_true", help="replace an existing file")
    elif name == "logger":
        p.add_argument("--config", required=True, help="rig configuration (TOML)")
        p.add_argument("--bind", default="127.0.0.1:7400", help="control endpoint HOST:PORT (default 127.0.0.1:7400)")
        p.add_argument("--token", default=None, help="token the console must present (required off loopback; "
                       "or PHENORIG_TOKEN)")
        p.add_argument("--log-dir", default="logs", help="folder for the session logs (default ./logs)")
    elif name == "analyze":
        p.add_argument("log", nargs="?", help="MCAP log")
        p.add_argument("--out", default=None, help="output folder (required with a LOG)")
        p.add_argument("--no-rrd", action="store_true", help="do not write analysis.rrd")
        _add_settings_arguments(p)
        p.add_argument("--print-settings", action="store_true",
                       help="print every setting of --kind with its default and meaning, and exit (no LOG needed)")
        p.add_argument("--kind", default="auto", choices=("auto", "turntable", "canopy", "row", "seedling", "multiview"),
                       help="what the log shows (default: from the log; imported logs are analysed as canopy)")
        p.add_argument("--workers", type=int, default=None,
                       help="processes for the per-pair steps (canopy, row, seedling; default: one per core)")
        p.add_argument("--keypoints", default=None, choices=("detector", "geometric", "annotations"),
                       help="row leaves' C-M-S keypoints: the learned detector on the images (default), the "
                            "geometric detector on the stereo points, or the simulator's annotations as an oracle "
                            "(the same as --set row.keypoints=...)")
        p.add_argument("--force", action="store_true", help="replace an existing analysis in the output folder")
        p.add_argument("--allow-damaged", action="store_true",
                       help="analyse what is intact of a damaged log (lost pairs listed in damaged.csv)")
    elif name == "console":
        p.add_argument("--rig", default="127.0.0.1:7400", help="the rig logger's endpoint HOST[:PORT] (default 127.0.0.1:7400)")
        p.add_argument("--token", default=None, help="token for the rig's endpoint and for the page off loopback "
                       "(or PHENORIG_TOKEN)")
        p.add_argument("--bind", default="127.0.0.1:7480", help="where the page is served (default 127.0.0.1:7480)")
        p.add_argument("--no-viewer", action="store_true", help="do not stream to a rerun viewer")
    elif name == "view":
        p.add_argument("log", help="MCAP log")
        p.add_argument("--save", default=None, help="write the recording to this .rrd instead of opening a viewer")
        p.add_argument("--force", action="store_true", help="replace an existing recording")
    elif name == "calibrate":
        p.add_argument("log", nargs="?", help="MCAP log with chessboard pairs")
        p.add_argument("--left", default=None, help="folder (or glob) of left chessboard images")
        p.add_argument("--right", default=None, help="folder (or glob) of right chessboard images")
        p.add_argument("--board", default="9x6", help="inner corners COLSxROWS (default 9x6)")
        p.add_argument("--square", type=float, default=0.0254, help="square side in metres (default 0.0254)")
        p.add_argument("--out", required=True, help="calibration JSON to write")
        p.add_argument("--force", action="store_true", help="replace an existing calibration")
    elif name == "import":
        p.add_argument("--romi", default=None, metavar="DIR",
                       help="a ROMI plant-imager scan (images/, metadata/images/): consecutive views as pairs, each at "
                            "its own pose; recorded as kind multiview")
        p.add_argument("--colmap-metadata", default=None, metavar="DIR",
                       help="with --romi: the folder of ROMI's per-image colmap_camera metadata, if apart")
        p.add_argument("--pairs", default=None, help="pairs CSV: one row per pair (files, angle, distance, poses, ...; "
                       "see the README), instead of --left/--right")
        p.add_argument("--left", default=None, nargs="+", help="left images (files, folders or globs)")
        p.add_argument("--right", default=None, nargs="+", help="right images, in the same order")
        p.add_argument("--calib", default=None, help="calibration JSON of the cameras that took them (not with --romi)")
        p.add_argument("--out", required=True, help="MCAP log to write")
        p.add_argument("--kind", default=None, choices=("auto", "turntable", "canopy", "row", "seedling", "multiview"),
                       help="what the images show, stored for `phenorig analyze` (default: unset, analysis decides)")
        p.add_argument("--force", action="store_true", help="replace an existing log")
    elif name == "export":
        p.add_argument("log", help="MCAP log")
        p.add_argument("out", help="folder to write (new or empty)")
        p.add_argument("--raw", action="store_true",
                       help="keep raw Bayer images as single-channel mosaics (default: demosaiced RGB)")
    elif name == "disparity":
        p.add_argument("left", help="rectified left image")
        p.add_argument("right", help="rectified right image")
        p.add_argument("--out", required=True, help="disparity to write (.pfm or .npy)")
        p.add_argument("--force", action="store_true", help="replace an existing file")
        p.add_argument("--min-disparity", type=int, default=0, help="smallest disparity searched (px)")
        p.add_argument("--num-disparities", type=int, default=None,
                       help="disparities searched, a multiple of 16 (default: a quarter of the width, rounded up)")
        p.add_argument("--no-fill", action="store_true", help="leave invalid pixels NaN instead of filling holes")
        p.add_argument("--edge-filter", default="median", choices=("median", "wmf", "none"),
                       help="after filling: median of the filled pixels (default), or the slower, more accurate "
                       "weighted median of the whole map guided by the left image (wmf)")
        p.add_argument("--lr-check", default="internal", choices=("internal", "full"),
                       help="left-right check: SGBM's own, from its aggregated costs, and the right view matched on "
                       "its own along the left border (default); or against the right view matched on its own "
                       "everywhere (full: more accurate, 1.6 times the time)")
    elif name == "segment":
        p.add_argument("images", nargs="+", help="colour images")
        p.add_argument("--out", required=True, help="mask PNG for one image; a folder for several (<stem>.png)")
        p.add_argument("--kind", default=None, help="the segmenter of this analysis kind (turntable, canopy, row, seedling, multiview)")
        p.add_argument("--method", default=None, help="a segmenter by name: hsv (default), hsv_thin, svm, exg, leaf_edge")
        p.add_argument("--force", action="store_true", help="replace existing masks")
    elif name == "batch":
        p.add_argument("logs", nargs="+", help="MCAP logs (files, folders or globs)")
        p.add_argument("--out", required=True, help="output folder: one subfolder per log and the combined table")
        p.add_argument("--workers", type=int, default=None, help="parallel workers (default: one per core)")
        p.add_argument("--scheduler", default=None, help="a Dask distributed scheduler, tcp://HOST:PORT")
        _add_settings_arguments(p)
        p.add_argument("--allow-damaged", action="store_true",
                       help="analyse what is intact of damaged logs (lost pairs in each log's damaged.csv)")


def _add_settings_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--settings", default=None, metavar="FILE.toml",
                   help="analysis settings: one table per kind ([row], [canopy], ...); see --print-settings")
    p.add_argument("--set", action="append", default=None, metavar="KIND.NAME=VALUE",
                   help="one analysis setting, over --settings (repeatable), e.g. row.voxel_m=0.008")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="phenorig", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (_, help_text) in COMMANDS.items():
        _add_arguments(name, sub.add_parser(name, help=help_text, description=help_text))
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    module, func = COMMANDS[args.command][0].split(":")
    try:
        code = int(getattr(importlib.import_module(module), func)(args) or 0)
        sys.stdout.flush()  # a reader gone (`| head`) shows here, not at exit
        return code
    except BrokenPipeError:
        if not _stdout_gone():
            raise
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # nothing more to say, nor at exit
        return 141  # as a command stopped by SIGPIPE
    except UserError as e:
        if os.environ.get("PHENORIG_DEBUG"):
            raise
        print(f"phenorig {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # an output that cannot be written (a file where a folder should be, no permission, disk full)
        if os.environ.get("PHENORIG_DEBUG"):
            raise
        where = f"{e.filename}: " if e.filename else ""
        print(f"phenorig {args.command}: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"phenorig {args.command}: interrupted", file=sys.stderr)
        return 130
    except ModuleNotFoundError as e:
        extra = EXTRA_OF_MODULE.get((e.name or "").split(".")[0])
        if extra is None or os.environ.get("PHENORIG_DEBUG"):
            raise
        print(f"phenorig {args.command}: error: needs the [{extra}] extra (module {e.name} is not installed): "
              f"pip install 'phenorig[{extra}]'", file=sys.stderr)
        return 2


def _stdout_gone() -> bool:
    """Whether stdout is a pipe or socket whose reader has closed it."""
    try:
        poll = select.poll()
        poll.register(sys.stdout.fileno(), select.POLLOUT)
        return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poll.poll(0))
    except (AttributeError, OSError, ValueError):
        return False


if __name__ == "__main__":
    sys.exit(main())
