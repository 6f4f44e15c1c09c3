"""Record the runs the rig figures need, under data/runs (`make data`).

Each run goes through the E-box interface to the virtual rig with all its
non-idealities on; with an E/BOX connected the same experiments record the
real rig. A run is recorded again when its experiment or the rig's parameters
change (make sees both through this stage's dependency file).

These are build products: fixed names, replaced on every recording, and no
time of recording in them, so that the same code and parameters give the same
bytes (the files still name their backend).
"""

from __future__ import annotations

import tqdm

import tmd
from tmd import identify, recording, runs
from tmd.virtual import Nonidealities, VirtualRig

from .stage import PARAMS_DIR, ROOT, Context, run_stage

RUNS = ROOT / "data" / "runs"
SEED = 1
KP2_FRF = -5.0  # V/rad, the most the amplifier allows (5.4)
FRF_BANDWIDTH_KP = 250.0  # Hz, the noise of the 5.4 measurements
TORQUE_BANDWIDTHS = (500.0, 1000.0)  # Hz, Figs 3.19 and 3.20

# name -> (rig configuration and sensor, experiment, its settings, thesis figures)
EXPERIMENTS = {
    "frf-pato": (dict(config="pato"), identify.frf_experiment, {}, "2.6-2.8"),
    "frf-tmd": (dict(config="tmd"), identify.frf_experiment, {}, "2.17-2.19"),
    "frf-tmd-kp-5": (dict(config="tmd"), identify.frf_experiment,
                     dict(Kp2=KP2_FRF, bandwidth=FRF_BANDWIDTH_KP), "5.5, 5.6"),
    "frf-payload-pd": (dict(config="payload"), identify.frf_experiment,
                       dict(payload_controller="pd"), "2.12, 2.14"),
    "frf-payload-leadlag": (dict(config="payload"), identify.frf_experiment,
                            dict(payload_controller="leadlag"), "2.14"),
    "static-stiffness": (identify.static_ramp_rig(1), identify.static_ramp_experiment,
                         dict(dac=1), "2.5"),
    "static-torque": (identify.static_ramp_rig(2), identify.static_ramp_experiment,
                      dict(dac=2), "3.17"),
    **{f"torque-{bw:g}hz": (dict(config="tmd"), identify.torque_experiment,
                            dict(bandwidth=bw), fig)
       for bw, fig in zip(TORQUE_BANDWIDTHS, ("3.19", "3.20, 3.21"))},
}


def main(ctx: Context) -> None:
    params = tmd.load_params(PARAMS_DIR)
    nonideal = Nonidealities()
    for name, (rig_kw, experiment_fn, settings, figs) in tqdm.tqdm(
            EXPERIMENTS.items(), desc="recording runs", unit="run"):
        rig = VirtualRig(params, nonideal=nonideal, seed=SEED, **rig_kw)
        kwargs = dict(settings)
        if experiment_fn is not identify.static_ramp_experiment:
            kwargs["seed"] = SEED
        run, experiment, controller = experiment_fn(params, rig, **kwargs)
        experiment.update(rig=rig_kw, figures=figs)
        path = recording.save(RUNS / f"{name}.h5", run, experiment=experiment,
                             controller=controller, backend=f"virtual:{rig_kw['config']}",
                             seed=SEED, params=params, nonidealities=nonideal.as_dict(), rrd=True,
                             if_exists="replace", timestamp=False)
        ctx.add_output(path)
        ctx.add_output(path.with_suffix(".rrd"))
        ctx.number(f"{name}_samples", run.y.shape[0])
    ctx.number("kp2_frf", KP2_FRF)
    ctx.number("frf_bandwidth_kp", FRF_BANDWIDTH_KP)
    for bw in TORQUE_BANDWIDTHS:
        ctx.number(f"torque_bandwidth_{bw:g}hz", bw)


if __name__ == "__main__":
    run_stage("rig_runs", main)
