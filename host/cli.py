"""`phenorig`: the one command line of the rig, the console and the analysis.

Commands are looked up in a table of `module:function` names and imported only
when run, so `phenorig analyze` on a laptop never loads the rig's drivers, and
the host package depends on the others only through this table.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from protocol.errors import UserError

# name -> (module:function, help); arguments in _add_arguments
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("host.demo:main", "scan a simulated plant on the built-in rig, analyse it, print traits beside truth"),
    "scan": ("device.scan:main", "one acquisition session on the configured rig (real or simulated)"),
    "analyze": ("analysis.pipeline:main", "traits of one log: traits.csv, truth.csv, cloud.ply, analysis.rrd"),
    "doctor": ("device.doctor:main", "check every configured device: present, version, answering"),
    "info": ("device.logtools:info_main", "summarise a log: topics, counts, rates, pairs, drops, faults, duration"),
    "recover": ("device.logtools:recover_main", "rescue what a crash left of a log into a new, complete one"),
    "logger": ("device.logger:main", "the headless rig logger: runs sessions on command from the console"),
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
    elif name == "doctor":
        p.add_argument("--config", required=True, help="rig configuration (TOML)")
    elif name == "info":
        p.add_argument("log", help="MCAP log")
    elif name == "recover":
        p.add_argument("input", help="truncated or damaged MCAP log")
        p.add_argument("output", help="new MCAP log to write")
    elif name == "logger":
        p.add_argument("--config", required=True, help="rig configuration (TOML)")
        p.add_argument("--bind", default="127.0.0.1:7400", help="control endpoint HOST:PORT (default 127.0.0.1:7400)")
        p.add_argument("--token", default=None, help="token the console must present (required off loopback; "
                       "or PHENORIG_TOKEN)")
        p.add_argument("--log-dir", default="logs", help="folder for the session logs (default ./logs)")
    elif name == "analyze":
        p.add_argument("log", help="MCAP log")
        p.add_argument("--out", required=True, help="output folder")
        p.add_argument("--no-rrd", action="store_true", help="do not write analysis.rrd")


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
        return int(getattr(importlib.import_module(module), func)(args) or 0)
    except UserError as e:
        if os.environ.get("PHENORIG_DEBUG"):
            raise
        print(f"phenorig {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"phenorig {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
