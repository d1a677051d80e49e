"""`python -m datasets build|info|validate ...`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from datasets.schema import DatasetError


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="python -m datasets", description="foldcell datasets: episode logs -> Parquet datasets, labels, export")
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="turn episode logs (files or run directories) into a dataset, incrementally")
    b.add_argument("sources", nargs="+", type=Path)
    b.add_argument("--out", type=Path, required=True)
    b.add_argument("--strict", action="store_true", help="refuse crashed (.part) logs instead of skipping them")
    for name, text in (("info", "summarise a dataset"), ("validate", "check schema, hashes, images, labels, keys")):
        p = sub.add_parser(name, help=text)
        p.add_argument("dir", type=Path)
        p.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        if args.command == "build":
            from datasets.build import build

            r = build(args.sources, args.out, ["python", "-m", "datasets", *argv], strict=args.strict)
            print(f"{args.out}: added {r['added']} episodes ({r['already_present']} already present, {r['skipped_partial']} partial skipped); now {r['episodes']} episodes, {r['transitions']} transitions, {r['labels']} labels")
        elif args.command == "info":
            from datasets.validate import format_info, info

            r = info(args.dir)
            print(json.dumps(r) if args.json else format_info(r))
        elif args.command == "validate":
            from datasets.validate import validate

            problems = validate(args.dir)
            if problems:
                print(f"{args.dir}: {len(problems)} problem(s)", file=sys.stderr)
                for p in problems:
                    print(f"  {p}", file=sys.stderr)
                return 1
            print(f"{args.dir}: valid")
    except DatasetError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
