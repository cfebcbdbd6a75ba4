"""Side-by-side environment throughput: jaxrace with and without rendering, on 1 and 2 CPU host devices,
beside gymnasium's CarRacing-v3 with random actions, in one run on this machine.

    .venv/bin/python experiments/bench_env.py                 # table on stderr, JSON to experiments/results/
    .venv/bin/python experiments/bench_env.py --batches 1,64,1024,4096 --steps 100

Same code as `jaxrace bench env --json` (jaxrace/bench.py); this script also stores the JSON with the
machine's description so the figure can be quoted later. CarRacing-v3 needs the `bench` extra
(gymnasium[box2d]); without it that figure is null.
"""

import json
import os
import platform
import sys
import time
from pathlib import Path

from jaxrace.cli import build_parser
from jaxrace.cli.bench import run_env_bench


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    out = Path(__file__).parent / "results" / "bench_env.json"
    if "--out" in argv:
        i = argv.index("--out")
        out = Path(argv[i + 1])
        del argv[i : i + 2]
    args = build_parser().parse_args(["bench", "env", "--json", *argv])
    result = run_env_bench(args)
    import jax

    result["machine"] = {
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "load_average_at_end": os.getloadavg(),
        "date": time.strftime("%Y-%m-%d %H:%M"),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    print(json.dumps(result, sort_keys=True))
    print(f"wrote {out}", file=sys.stderr)


if __name__ == "__main__":
    main()
