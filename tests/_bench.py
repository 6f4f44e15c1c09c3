"""What the benchmark scripts share: their results go into build/bench.json."""

import json
import os
from pathlib import Path

OUT = Path(__file__).resolve().parent.parent / "build" / "bench.json"


def write_section(name: str, result: dict) -> None:
    """Put `result` under `name` in build/bench.json, keeping the other sections."""
    OUT.parent.mkdir(parents=True, exist_ok=True)
    data = json.loads(OUT.read_text()) if OUT.exists() else {}
    data[name] = result
    tmp = OUT.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, OUT)
