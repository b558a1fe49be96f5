"""The rig message schemas of docs/data.md, from protocol/topics.py.

    python -m tests.schema_reference [--doc docs/data.md]

Rewrites the block between the page's two schema markers with one table per JSON schema (its
topic, description and every field with its type); without --doc it prints the block. A test
checks that the committed page holds what this script makes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from protocol import topics

START = "<!-- rig message schemas: made by python -m tests.schema_reference; do not edit by hand -->"
END = "<!-- end of rig message schemas -->"


def type_text(spec: dict) -> str:
    t = spec.get("type", "any")
    t = " or ".join(t) if isinstance(t, list) else t
    if t == "array" and "items" in spec:
        t = f"array of {type_text(spec['items'])}"
    return t


def block() -> str:
    by_schema: dict[str, list[str]] = {}
    for topic, name in topics.TOPIC_SCHEMAS.items():
        by_schema.setdefault(name, []).append(topic)
    out = [START]
    for name, schema in topics.SCHEMAS.items():
        where = ", ".join(f"`{t}`" for t in by_schema.get(name, [])) or "no topic"
        out += ["", f"### `{name}` ({where})", "", schema.get("description", ""), "",
                "| field | type | required | meaning |", "|---|---|---|---|"]
        required = set(schema.get("required", []))
        for field, spec in schema.get("properties", {}).items():
            out.append(f"| `{field}` | {type_text(spec)} | {'yes' if field in required else ''} | "
                       f"{spec.get('description', '').replace('|', '/')} |")
    out.append(END)
    return "\n".join(out)


def with_block(text: str) -> str:
    start, end = text.find(START), text.find(END)
    if start < 0 or end < start:
        raise ValueError("no schema block (the two marker comments of tests/schema_reference.py)")
    return text[:start] + block() + text[end + len(END):]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.schema_reference", description=__doc__.split("\n")[0])
    ap.add_argument("--doc", type=Path, help="rewrite this page's schema block (default: print the block)")
    args = ap.parse_args(argv)
    if not args.doc:
        print(block())
        return 0
    try:
        args.doc.write_text(with_block(args.doc.read_text()))
    except (OSError, ValueError) as e:
        print(f"error: {args.doc}: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
