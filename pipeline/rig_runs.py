"""Record the runs the rig figures need, under data/runs (`make data`).

Each run goes through the E-box interface to the virtual rig with all its
non-idealities on; with an E/BOX connected the same experiments record the
real rig. A run is recorded again when its experiment or the rig's parameters
change (make sees both through this stage's dependency file).
"""

from __future__ import annotations

import tqdm

import tmd
from tmd import identify, runs
from tmd.virtual import Nonidealities, VirtualRig

from .stage import ROOT, Context, run_stage

RUNS = ROOT / "data" / "runs"
SEED = 1
# name -> (configuration, Kp2 [V/rad], D2 [V s/rad], thesis figures)
EXPERIMENTS = {
    "frf-pato": ("pato", 0.0, 0.0, "2.6-2.8"),
    "frf-tmd": ("tmd", 0.0, 0.0, "2.17-2.19"),
    "frf-tmd-kp-5": ("tmd", -5.0, 0.0, "5.5, 5.6"),  # Kp2 = -5 V/rad (5.4)
}


def main(ctx: Context) -> None:
    params = tmd.load_params()
    nonideal = Nonidealities()
    for name, (config, kp2, d2, figs) in tqdm.tqdm(EXPERIMENTS.items(), desc="recording runs",
                                                  unit="run"):
        rig = VirtualRig(params, config, nonideal, seed=SEED)
        run, experiment, controller = identify.frf_experiment(params, rig, seed=SEED, Kp2=kp2, D2=d2)
        experiment.update(config=config, figures=figs)
        path = runs.save_run(RUNS / f"{name}.h5", run, experiment=experiment,
                             controller=controller, backend=f"virtual:{config}", seed=SEED,
                             params=params, nonidealities=nonideal.as_dict(), rrd=True)
        ctx.add_output(path)
        ctx.add_output(path.with_suffix(".rrd"))
        ctx.number(f"{name}_samples", run.y.shape[0])
    ctx.number("kp2_frf", EXPERIMENTS["frf-tmd-kp-5"][1])


if __name__ == "__main__":
    run_stage("rig_runs", main)
