"""Run one stage: ``python -m pipeline.run <stage>`` (what the Makefile does)."""

import importlib
import sys

from .stage import run_stage


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m pipeline.run STAGE", file=sys.stderr)
        return 2
    name = argv[0]
    try:
        module = importlib.import_module(f"pipeline.{name}")
    except ModuleNotFoundError:
        print(f"pipeline.run: no stage {name!r} (pipeline/{name}.py)", file=sys.stderr)
        return 2
    run_stage(name, module.main)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
