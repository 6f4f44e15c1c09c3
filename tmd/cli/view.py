"""``tmd view``: a recorded run in the Rerun viewer."""

from __future__ import annotations

from ._common import add_params


def register(sub, shared) -> None:
    p = sub.add_parser("view", help="open a recorded run in the Rerun viewer",
                       description="Open a run (its .h5 or .rrd) in the Rerun viewer: theta1, "
                       "theta2, the DAC voltages, the TMD current and the force, with the run's "
                       "settings. A missing .rrd is made from the .h5. The viewer is the one "
                       "installed beside this Python (else the first rerun on PATH).")
    p.add_argument("run", metavar="RUN", help="data/runs/NAME.h5 or .rrd")
    p.add_argument("--web", action="store_true",
                   help="serve the web viewer on 127.0.0.1 instead of opening a window")
    p.add_argument("--print", dest="print_only", action="store_true",
                   help="print the viewer command instead of running it")
    add_params(p, help="parameter directory, for the units of a missing .rrd")
    p.set_defaults(func=run)


def run(args) -> int:
    import shlex
    import subprocess
    from pathlib import Path

    from .. import rerun_log
    from ..params import load_params

    path = Path(args.run)
    rrd = path.with_suffix(".rrd")
    if path.suffix not in (".h5", ".rrd"):
        raise OSError(f"{path}: expected a run file (.h5) or its viewing copy (.rrd)")
    if rrd.exists():
        rerun_log.check_rrd(rrd)
    else:
        rerun_log.view_copy(path.with_suffix(".h5"), load_params(args.params))
    cmd = rerun_log.viewer_command(rrd, web=args.web)
    if args.print_only:
        print(shlex.join(cmd))
        return 0
    return subprocess.call(cmd)
