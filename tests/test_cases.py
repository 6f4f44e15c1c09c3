"""Every input of the command line's fault campaign, as one table.

Each case is a command, the exit status it must give and a fragment of the message it
must print. A case that raises (a traceback) fails; a refused case (status 2) must
print exactly one ``tmd: error:`` line, and leave no output file and no run file
behind: bad input is refused before any measurement is spent on it.

The cases run in this process (``tmd.cli.main(argv)``), not one interpreter each, so
the table of some 300 cases takes seconds. Placeholders in a command: ``{out}`` an
output file, ``{runs}`` a runs folder, ``{dir}`` an existing folder, ``{params:NAME}``
a parameter folder spoiled by :data:`PARAM_EDITS` [NAME], ``{file:NAME}`` a file made
by :data:`FILES` [NAME].
"""

from __future__ import annotations

import os
import re
import shutil
import stat
from pathlib import Path

import h5py
import numpy as np
import pytest

from conftest import run_tmd

ROOT = Path(__file__).resolve().parent.parent
PARAMS = ROOT / "data" / "params"

# ------------------------------------------------------------------ the commands

STUDY_P = "study passive --freq 30 --grid 3 --protocol steady --json {out}"
STUDY_A = "study active --freq 30 --grid 3 --protocol steady --json {out}"
RIG = "--runs {runs} --no-rrd --json {out}"
FRF = "identify frf --duration 8 --resolution 2 " + RIG
STIFF = "identify stiffness --period 1 " + RIG
STATIC = "identify static-torque --period 1 " + RIG
TORQUE = "identify torque --duration 16 " + RIG
CHECK = "ebox check --emulate --seconds 0.1 --max-miss-rate 1"
BAD = ["0", "-1", "nan", "-nan", "inf", "-inf", "1e308", "-1e308"]


def _numeric(base, option, bad, fragment, code=2):
    """Cases `base option v` for each value of `bad`, all refused naming `fragment`."""
    return [(f"{base} {option} {v}", code, fragment) for v in bad]


CASES: list[tuple[str, int, str]] = [
    # -- what runs (cheap settings): exit 0
    ("modes --setup tmd", 0, ""),
    ("modes --setup pato --json", 0, ""),
    (STUDY_P, 0, ""),
    (STUDY_A, 0, ""),
    (STUDY_A + " --Kp2-range -1e1 -5e0", 0, ""),  # negative numbers with an exponent
    (STUDY_A + " --Kp2-range -1E+1 -0.5e1 --d2 0", 0, ""),
    (STUDY_P + " --k-rod-range 5e-2 1.5e-1 --d2-range 1e-6 1e-4", 0, ""),
    (STIFF, 0, ""),
    (STATIC + " --current 1", 0, ""),
    ("view --print {file:good.h5}", 0, ""),
    # -- argparse: missing or unknown options, bad types and choices
    ("", 2, "required: COMMAND"),
    ("nope", 2, "invalid choice"),
    ("modes", 2, "--setup"),
    ("modes --setup nope", 2, "invalid choice"),
    ("modes --setup tmd --bogus", 2, "unrecognized arguments"),
    ("study", 2, "kind"),
    ("study passive --json {out}", 2, "--freq"),
    ("study passive --freq 30", 2, "--json"),
    ("study sideways --freq 30 --json {out}", 2, "invalid choice"),
    ("study passive --freq x --json {out}", 2, "invalid float value"),
    (STUDY_P + " --grid 2.5", 2, "invalid int value"),
    (STUDY_P + " --grid nan", 2, "invalid int value"),
    (STUDY_P + " --criterion nope", 2, "invalid choice"),
    (STUDY_P + " --k-rod-range 1", 2, "expected 2 arguments"),
    (STUDY_A + " --Kp2-range -1e1", 2, "expected 2 arguments"),
    ("identify", 2, "EXPERIMENT"),
    ("identify frf", 2, "--json"),
    ("identify bogus --json {out}", 2, "invalid choice"),
    (FRF + " --config nope", 2, "invalid choice"),
    (FRF + " --payload-controller pid", 2, "invalid choice"),
    (FRF + " --rig real", 2, "invalid choice"),
    (FRF + " --seed x", 2, "invalid int value"),
    (FRF + " --seed 1e23", 2, "invalid int value"),
    (FRF + " --seed 1.5", 2, "invalid int value"),
    ("ebox", 2, "COMMAND"),
    ("ebox probe", 2, "invalid choice"),
    (CHECK + " --seed x", 2, "invalid int value"),
    ("view", 2, "RUN"),
    # -- study: frequency, amplitude, grid, ranges, protocol, criterion
    (STUDY_P.replace("--freq 30", "--freq 0"), 2, "must be positive"),
    (STUDY_P.replace("--freq 30", "--freq -1e1"), 2, "must be positive"),
    (STUDY_P.replace("--freq 30", "--freq nan"), 2, "must be positive"),
    (STUDY_P.replace("--freq 30", "--freq inf"), 2, "must be positive"),
    (STUDY_P.replace("--freq 30", "--freq -inf"), 2, "must be positive"),
    (STUDY_P.replace("--freq 30", "--freq 1024"), 2, "Nyquist"),
    (STUDY_P.replace("--freq 30", "--freq 1e308"), 2, "Nyquist"),
    (STUDY_A.replace("--freq 30", "--freq 1024"), 2, "Nyquist"),
    (STUDY_P.replace("steady", "rest-1s").replace("--freq 30", "--freq 1024"), 2, "Nyquist"),
    *_numeric(STUDY_P, "--amplitude", BAD, "--amplitude"),
    (STUDY_P + " --amplitude 1e7", 2, "--amplitude must be within"),
    (STUDY_P + " --grid 0", 2, "--grid must be at least 1"),
    (STUDY_P + " --grid -1", 2, "--grid must be at least 1"),
    (STUDY_P + " --grid 4000", 2, "GiB"),
    (STUDY_P + " --grid 100000", 2, "GiB"),
    (STUDY_P + " --grid 1000000000000000000000000000", 2, "GiB"),
    (STUDY_P + " --k-rod-range 0.1 0.05", 2, "is empty"),
    (STUDY_P + " --k-rod-range 0 0.1", 2, "positive bounds"),
    (STUDY_P + " --k-rod-range -0.1 0.1", 2, "positive bounds"),
    (STUDY_P + " --k-rod-range nan 0.1", 2, "positive bounds"),
    (STUDY_P + " --k-rod-range 0.1 inf", 2, "positive bounds"),
    (STUDY_P + " --k-rod-range -inf 0.1", 2, "positive bounds"),
    (STUDY_P + " --d2-range 1e-4 1e-6", 2, "is empty"),
    (STUDY_P + " --d2-range -1e-6 1e-4", 2, "positive bounds"),
    (STUDY_P + " --d2-range nan nan", 2, "positive bounds"),
    (STUDY_P + " --d2-range 1e-6 inf", 2, "positive bounds"),
    (STUDY_A + " --Kp2-range 1 -1", 2, "is empty"),
    (STUDY_A + " --Kp2-range 0 2e304", 2, "--Kp2-range: each bound's size must be at most"),
    (STUDY_A + " --D2-range 1e-5 1e300", 2, "--D2-range: each bound's size must be at most"),
    (STUDY_P + " --k-rod-range 0.1 1e300", 2, "--k-rod-range: each bound's size"),
    (STUDY_P + " --d2-range 1e-6 1e300", 2, "--d2-range: each bound's size"),
    (STUDY_A + " --Kp2-range nan 1", 2, "must be finite"),
    (STUDY_A + " --Kp2-range -inf 1", 2, "must be finite"),
    (STUDY_A + " --Kp2-range 0 inf", 2, "must be finite"),
    (STUDY_A + " --D2-range 1e-3 1e-5", 2, "is empty"),
    (STUDY_A + " --D2-range -1e-5 1e-3", 2, "positive bounds"),
    (STUDY_A + " --D2-range 0 1e-3", 2, "positive bounds"),
    (STUDY_A + " --D2-range nan 1e-3", 2, "positive bounds"),
    (STUDY_A.replace("--freq 30", "--freq 5") + " --Kp2-range -20 -13", 2, "no stable point"),
    *_numeric(STUDY_A, "--k-rod", ["0", "-1", "nan", "inf", "-inf", "1e300", "1e-300"], "--k-rod"),
    *_numeric(STUDY_A, "--d2", ["-1", "-1e-9", "nan", "-nan", "inf", "-inf", "1e300"], "--d2"),
    (STUDY_A + " --d2 0", 0, ""),
    (STUDY_P + " --Kp2-range -1 1", 2, "--Kp2-range does not apply to a passive study"),
    (STUDY_P + " --D2-range 1e-5 1e-3", 2, "--D2-range does not apply to a passive study"),
    (STUDY_P + " --k-rod 0.2", 2, "--k-rod does not apply to a passive study"),
    (STUDY_P + " --d2 nan", 2, "--d2 does not apply to a passive study"),
    (STUDY_P + " --k-rod 0.2 --d2 0", 2, "--k-rod, --d2 do not apply"),
    (STUDY_A + " --k-rod-range 0.1 1", 2, "--k-rod-range does not apply to an active study"),
    (STUDY_A + " --d2-range 1e-6 1e-4", 2, "--d2-range does not apply to an active study"),
    (STUDY_P + " --criterion mean", 2, "has no controller"),
    (STUDY_P + " --criterion extracted", 2, "has no controller"),
    (STUDY_P.replace("steady", "rest-0s"), 2, "positive run"),
    (STUDY_P.replace("steady", "rest-x"), 2, "protocol"),
    (STUDY_P.replace("steady", "sometimes"), 2, "protocol"),
    (STUDY_P.replace("steady", "rest-nans"), 2, "protocol"),
    (STUDY_P.replace("steady", "rest-infs"), 2, "protocol"),
    (STUDY_P.replace("steady", "rest-1s-last-2s"), 2, "protocol"),
    (STUDY_P.replace("{out}", "{dir}"), 2, "is a folder"),
    (STUDY_P.replace("{out}", "{dir}/nowhere/out.json"), 2, "does not exist"),
    (STUDY_P + " --params {dir}/nowhere", 2, "does not exist"),
    # -- identify frf: every numeric option
    *_numeric(FRF, "--duration", BAD, "--duration"),
    (FRF.replace("--duration 8", "--duration 1e7"), 2, "a run file holds"),
    (FRF.replace("--duration 8", "--duration 1.5"), 2, "too short for a resolution"),
    (FRF.replace("--duration 8", "--duration 1e-6"), 2, "less than one sample"),
    *_numeric(FRF, "--rms", BAD, "--rms"),
    (FRF + " --rms 20", 2, "--rms must be within"),
    (FRF + " --rms 4", 2, "beyond the DAC's"),
    (FRF + " --rms 1.5", 2, "current limit"),
    *_numeric(FRF, "--resolution", BAD, "--resolution"),
    (FRF + " --resolution 5000", 2, "too few lines"),
    (FRF + " --resolution 1e-3", 2, "too short for a resolution"),
    *_numeric(FRF, "--bandwidth", BAD, "--bandwidth"),
    (FRF + " --bandwidth 1024", 2, "Nyquist"),
    *_numeric(FRF, "--Kp2", ["nan", "inf", "-inf", "1e308", "-1e308"], "--Kp2"),
    *_numeric(FRF, "--D2", ["nan", "inf", "-inf", "1e308", "-1e308"], "--D2"),
    *_numeric(FRF, "--max-saturation", ["-0.1", "1.5", "nan", "inf", "-inf"], "--max-saturation"),
    (FRF + " --seed -1", 2, "--seed must be an integer from 0"),
    (FRF + " --seed 100000000000000000000000", 2, "--seed must be an integer from 0"),
    (FRF + " --seed 9223372036854775808", 2, "--seed must be an integer from 0"),
    (FRF + " --emulate", 2, "--emulate does not apply to --rig virtual"),
    (FRF + " --ifname eth0", 2, "--ifname does not apply to --rig virtual"),
    (FRF + " --recover", 2, "--recover does not apply to --rig virtual"),
    (FRF + " --rig ebox", 2, "needs --ifname IF"),
    (FRF + " --rig ebox --emulate --ifname eth0", 2, "exclude each other"),
    (FRF + " --rig ebox --ideal --ifname eth0", 2, "--ideal"),
    (FRF.replace("{runs}", "{dir}/nowhere"), 2, "does not exist"),
    (FRF.replace("{runs}", "{file:notes.txt}"), 2, "is not a folder"),
    (FRF.replace("{out}", "{dir}"), 2, "is a folder"),
    (FRF.replace("{out}", "{dir}/nowhere/f.json"), 2, "does not exist"),
    (FRF + " --params {dir}/nowhere", 2, "does not exist"),
    (FRF + " --params {file:notes.txt}", 2, "does not exist"),
    # -- identify stiffness and static-torque
    *[(f"{base} --period {v}", 2, "--period")
      for base in (STIFF, STATIC) for v in BAD + ["1e-4", "1e-3", "0.5", "1e8"]],
    *[(f"{base} --current {v}", 2, "--current")
      for base in (STIFF, STATIC) for v in BAD + ["1.6", "100"]],
    (STIFF + " --current 1e-5", 2, "turns the rod by 10 encoder counts"),
    (STIFF + " --seed -1", 2, "--seed"),
    (STATIC + " --emulate", 2, "--emulate does not apply"),
    (STIFF.replace("{out}", "{dir}"), 2, "is a folder"),
    # -- identify torque
    *_numeric(TORQUE, "--tolerance", BAD, "--tolerance"),
    (TORQUE + " --tolerance 21", 2, "--tolerance must be within (0, 20] dB"),
    *_numeric(TORQUE, "--bandwidth", BAD, "--bandwidth"),
    (TORQUE + " --bandwidth 1024", 2, "Nyquist"),
    *_numeric(TORQUE, "--duration", BAD + ["1e7"], "--duration"),
    (TORQUE.replace("--duration 16", "--duration 8"), 2, "too short for a resolution"),
    *_numeric(TORQUE, "--rms", ["0", "nan", "inf", "-1"], "--rms"),
    (TORQUE + " --max-saturation nan", 2, "--max-saturation"),
    (TORQUE + " --seed -1", 2, "--seed"),
    (TORQUE + " --ifname eth0", 2, "--ifname does not apply"),
    # -- ebox check
    *_numeric(CHECK, "--seconds", BAD + ["1e-6", "0.01", "1e7"], "--seconds"),
    *_numeric(CHECK, "--max-miss-rate", ["-0.1", "nan", "-nan", "inf", "-inf", "2", "1e308"],
              "--max-miss-rate"),
    (CHECK + " --seed -1", 2, "--seed"),
    ("ebox check", 2, "tmd ebox check needs --ifname IF"),
    ("ebox check --seconds nan", 2, "--seconds"),
    (CHECK + " --ifname eth0", 2, "exclude each other"),
    (CHECK + " --json {dir}", 2, "is a folder"),
    (CHECK + " --json {dir}/nowhere/c.json", 2, "does not exist"),
    (CHECK + " --params {dir}/nowhere", 2, "does not exist"),
    # -- view: run files and their viewing copies
    ("view --print {dir}/missing.h5", 2, "no such run file"),
    ("view --print {file:notes.txt}", 2, "expected a run file"),
    ("view --print {file:text.rrd}", 2, "not a Rerun recording"),
    ("view --print {file:text-beside.h5}", 2, "not a Rerun recording"),
    ("view --print {file:folder.h5}", 2, "not a regular file"),
    ("view --print {file:empty.h5}", 2, "not a readable HDF5 file"),
    ("view --print {file:truncated.h5}", 2, "not a readable HDF5 file"),
    ("view --print {file:garbage.h5}", 2, "not a readable HDF5 file"),
    ("view --print {file:foreign.h5}", 2, "not a tmd run file"),
    ("view --print {file:old-schema.h5}", 2, "schema version"),
    ("view --print {file:no-channel.h5}", 2, "channel 'theta2' is missing"),
    ("view --print {file:no-attribute.h5}", 2, "attributes missing"),
    ("view --print {file:string-rate.h5}", 2, "sample rate"),
    ("view --print {file:zero-rate.h5}", 2, "sample rate"),
    ("view --print {file:nan-rate.h5}", 2, "sample rate"),
    ("view --print {file:huge-rate.h5}", 2, "sample rate"),
    ("view --print {file:crafted.h5}", 2, "a run file may hold"),
    ("view --print {file:crafted-below-limit.h5}", 2, "crafted or broken"),
    ("view --print {file:too-long.h5}", 2, "more than the"),
    ("view --print {file:ragged.h5}", 2, "different lengths"),
    ("view --print {file:2d.h5}", 2, "not a 1-D numeric dataset"),
    ("view --print {file:text-channel.h5}", 2, "not a 1-D numeric dataset"),
    ("view --print {file:group-channel.h5}", 2, "not a 1-D numeric dataset"),
    ("view --print {file:bad-scale.h5}", 2, "bad scale"),
    ("view --print {file:bad-json.h5}", 2, "not valid JSON"),
    ("view --print {file:bad-seed.h5}", 2, "seed"),
    ("view --print {file:bad-valid.h5}", 2, "'valid'"),
    ("view --print {file:flipped-bytes.h5}", 2, "corrupt"),
    ("view --print {file:good.h5} --params {dir}/nowhere", 0, ""),  # the .rrd exists
    # -- hostile run files: data, never paths to other files (the second campaign)
    ("view --print {file:external-storage.h5}", 2, "keeps its data in external files"),
    ("view --print {file:external-urandom.h5}", 2, "keeps its data in external files"),
    ("view --print {file:external-link.h5}", 2, "is a ExternalLink"),
    ("view --print {file:soft-link.h5}", 2, "is a SoftLink"),
    ("view --print {file:virtual.h5}", 2, "virtual dataset"),
    ("view --print {file:lzf.h5}", 2, "stored with filter 32000"),
    ("view --print {file:big-chunk.h5}", 2, "declares chunks of"),
    ("view --print {file:gzip-zeros.h5}", 2, "a run file may hold"),
    ("view --print {file:fifo.h5}", 2, "not a regular file"),
    ("view --print {file:array-schema.h5}", 2, "is an array of shape"),
    ("view --print {file:array-reason.h5}", 2, "is an array of shape"),
    ("view --print {file:number-backend.h5}", 2, "'backend' is not text"),
    ("view --print {file:deep-experiment.h5}", 2, "nested too deeply"),
    ("view --print {file:deep-but-parsed.h5}", 2, "nests more than 32 deep"),
    ("view --print {file:huge-int-experiment.h5}", 2, "not valid JSON"),
    ("view --print {file:string-experiment.h5}", 2, "'experiment' is not an object"),
    ("view --print {file:list-timing.h5}", 2, "'timing' is not an object"),
    ("view --print {file:null-controller.h5}", 2, "'controller' is not an object"),
    ("view --print {file:number-saturation.h5}", 2, "'saturation' is not an object"),
    ("view --print {file:list-nonidealities.h5}", 2, "'nonidealities' is not an object"),
    ("view --print {file:nan-timing.h5}", 2, "not valid JSON"),
    ("view --print {file:inf-experiment.h5}", 2, "not valid JSON"),
    ("view --print {file:nperseg-abc.h5}", 2, "nperseg 'abc'"),
    ("view --print {file:nperseg-negative.h5}", 2, "nperseg -5"),
    ("view --print {file:nperseg-zero.h5}", 2, "nperseg 0"),
    ("view --print {file:nperseg-null.h5}", 2, "nperseg None"),
    ("view --print {file:bandwidth-x.h5}", 2, "bandwidth_hz 'x'"),
    ("view --print {file:negative-scale.h5}", 2, "bad scale"),
    ("view --print {file:inf-scale.h5}", 2, "bad scale"),
    ("view --print {file:zero-samples.h5}", 2, "holds no samples"),
    ("view --print {file:hash-number.h5}", 2, "params_sha256"),
]

# -- parameter files: each spoiled one way, read by `tmd modes` and by a recording
PARAM_EDITS = {
    "non-utf8": ("tmd.toml", None, b"\xff\xfe[I1]\nvalue = 1\n"),
    "latin1-note": ("tmd.toml", "I1", ('note = "', 'note = "caf\xe9 ')),
    "syntax": ("pato.toml", None, b"[I1\nvalue = 1\n"),
    "empty": ("ebox.toml", None, b""),
    "binary": ("rig.toml", None, bytes(range(256))),
    "I2-negative": ("tmd.toml", "I2", "-2.51e-6"),
    "I2-zero": ("tmd.toml", "I2", "0.0"),
    "I2-huge": ("tmd.toml", "I2", "1e300"),
    "I2-tiny": ("tmd.toml", "I2", "1e-300"),
    "I1-huge": ("pato.toml", "I1", "1e300"),
    "I1-tiny": ("payload.toml", "I1", "1e-300"),
    "I-motor-huge": ("actuators.toml", "I_motor", "1e300"),
    "k-rod-huge": ("tmd.toml", "k_rod", "1e300"),
    "k-rod-tiny": ("tmd.toml", "k_rod", "1e-300"),
    "d2-huge": ("tmd.toml", "d2", "1e300"),
    "rate-huge": ("ebox.toml", "sample_rate", "1e308"),
    "rate-tiny": ("ebox.toml", "sample_rate", "1e-300"),
    "rate-one": ("ebox.toml", "sample_rate", "1.0"),
    "rate-nan": ("ebox.toml", "sample_rate", "nan"),
    "rate-string": ("ebox.toml", "sample_rate", '"fast"'),
    "bits-huge": ("ebox.toml", "adc_bits", "4096"),
    "counts-float": ("rig.toml", "encoder_counts", "2000.5"),
    "counts-huge": ("rig.toml", "encoder_counts", "10000000000000"),
    "limit-huge": ("rig.toml", "current_limit", "1e30"),
    "ampl-tiny": ("actuators.toml", "ampl", "1e-30"),
    "Ke-inf": ("actuators.toml", "Ke", "inf"),
    "zeta-huge": ("payload.toml", "zeta", "1e6"),
    "K1-huge": ("payload.toml", "K1", "1e300"),
    "mass-huge": ("pato.toml", "m", "1e300"),
    "radius-tiny": ("pato.toml", "r", "1e-300"),
    "noise-huge": ("rig.toml", "force_noise", "1e300"),
    "bool-value": ("tmd.toml", "k1", "true"),
    "array-value": ("tmd.toml", "k1", "[1, 2]"),
    "missing-file": ("ebox.toml", None, None),
    "folder-file": ("ebox.toml", None, "folder"),
    # values in another unit: a mode out of band, and the units that bring it in
    "I2-in-g-cm2": ("tmd.toml", "I2", "25.1"),
    "k-rod-in-N-mm": ("pato.toml", "k_rod", "260.0"),
    "rate-ten": ("ebox.toml", "sample_rate", "10.0"),
    "adc-range-tiny": ("ebox.toml", "adc_range", "1e-300"),
    "int-401-digits": ("tmd.toml", "k1", "1" + "0" * 400),
    "array-3000-deep": ("tmd.toml", "k1", "[" * 3000 + "]" * 3000),
    "unknown-key": ("tmd.toml", None, ("append", '[furlong]\nvalue = 1.0\nunit = "m"\n'
                                                 'section = "x"\n')),
    "fifo-file": ("ebox.toml", None, "fifo"),
    "device-file": ("ebox.toml", None, "device"),
    "file-300k": ("ebox.toml", None, ("append", "#" * 300_000 + "\n")),
}
PARAM_MESSAGES = {
    "non-utf8": "not UTF-8", "latin1-note": "not UTF-8", "syntax": "not valid TOML",
    "empty": "required key", "binary": "not UTF-8", "I2-negative": "must be positive",
    "I2-zero": "must be positive", "missing-file": "parameter file is missing",
    "folder-file": "is a folder", "rate-nan": "must be finite", "Ke-inf": "must be finite",
    "rate-string": "must be a number", "bool-value": "must be a number",
    "array-value": "must be a number", "counts-float": "must be an integer",
    "I2-in-g-cm2": "looks like kg mm^2 (2.51e-05 kg m^2 puts it at 16.2 Hz) or g cm^2",
    "k-rod-in-N-mm": "looks like N mm/rad (0.26 N m/rad puts it at 42.5 Hz)",
    "rate-ten": "above the Nyquist frequency 5 Hz", "int-401-digits": "(401 digits)",
    "array-3000-deep": "nested too deeply", "unknown-key": "unknown key 'furlong'",
    "fifo-file": "not a regular file", "device-file": "not a regular file",
    "file-300k": "more than the 262144",
}
for _name in PARAM_EDITS:
    _msg = PARAM_MESSAGES.get(_name, "outside the plausible range")
    CASES.append((f"modes --setup tmd --params {{params:{_name}}}", 2, _msg))
    CASES.append((STIFF + f" --params {{params:{_name}}}", 2, _msg))
CASES.append((STUDY_P + " --params {params:I2-tiny}", 2, "outside the plausible range [1e-10, 1000]"))
CASES.append((CHECK + " --params {params:rate-huge}", 2, "outside the plausible range [10, 100000]"))

# the tuner's options (its own issue, fixed there): the two tracebacks of the campaign
TUNE_CASES = [
    ("tune --freq 30 --d2 nan --json {out}", 2, "--d2"),
    ("tune --freq 30 --k-rod nan --json {out}", 2, "--k-rod"),
    ("tune --freq 30 --start -1e1 1e-4 --json {out}", 2, "start"),  # -1e1 read as a number
]
CASES += TUNE_CASES

# the second campaign's up-front refusals: nonsense is refused before a rig opens
TUNE_RIG = "tune --rig virtual --freq 30 --runs {runs} --no-rrd --json {out}"
SIMULATE = "ebox simulate --ifname lo"
CASES += [
    *_numeric(SIMULATE, "--seconds", ["0", "-5", "nan", "-nan", "inf", "-inf"], "--seconds"),
    (STIFF.replace("{runs}", "{empty}"), 2, "--runs is empty"),
    (TUNE_RIG.replace("{runs}", "{empty}"), 2, "--runs is empty"),
    (STIFF + " --rt-cpu 0", 2, "--rt-cpu does not apply to --rig virtual"),
    (STIFF + " --rt", 2, "--rt does not apply to --rig virtual"),
    (STIFF + " --rig ebox --emulate --rt-cpu 0", 2, "--rt-cpu pins the real-time cycle thread: "
                                                   "it needs --rt"),
    (STIFF + " --rig ebox --emulate --rt --rt-cpu -1", 2, "--rt-cpu -1: this process may run on"),
    (STIFF + " --rig ebox --emulate --rt --rt-cpu 4096", 2, "--rt-cpu 4096"),
    (CHECK + " --rt-cpu 0", 2, "it needs --rt"),
    (CHECK + " --rt --rt-cpu -1", 2, "--rt-cpu -1"),
    (CHECK + " --rt --rt-priority 0", 2, "--rt-priority is a SCHED_FIFO priority"),
    (CHECK + " --rt-priority 0", 2, "--rt-priority 0 is the real-time cycle thread's"),
    ("tune --freq 30 --rt-cpu 0 --json {out}", 2, "--rt-cpu does not apply to --rig model"),
    (TUNE_RIG + " --max-seconds 1e-9", 2, "less than one sample"),
    (TUNE_RIG + " --max-seconds 3", 2, "--max-seconds 3 s holds no tuning"),
    (TUNE_RIG + " --window 1e9", 2, "holds no tuning"),
    (TUNE_RIG + " --max-seconds 1e9", 2, "more than the 16777216 a run file holds"),
    ("study passive --freq 1e-300 --grid 3 --protocol steady --json {out}", 2, "--freq"),
    # the independent review's (tracebacks, a JSON over its run, late refusals)
    (SIMULATE + " --seconds 0.5 --seed -1", 2, "--seed must be an integer"),
    (TUNE_RIG + " --start 1e308 1e308", 2, "--start: Kp2 = 1e+308 V/rad is beyond"),
    (FRF.replace("{out}", "{dir}/frf.h5"), 2, "the name of a run file"),
    (STIFF.replace("{out}", "{dir}/static.rrd"), 2, "the name of a run file"),
    (FRF.replace("{out}", "{file:unread.json}"), 2, "a FIFO that no process reads"),
    ("modes --setup tmd --params {empty}", 2, "an empty name (--params '')"),
    ("view --print {file:empty-dataspace.h5}", 2, "not a 1-D numeric dataset"),
]


# ------------------------------------------------------------------ the files


def _edit_params(dst: Path, name: str) -> Path:
    fname, key, new = PARAM_EDITS[name]
    shutil.copytree(PARAMS, dst)
    path = dst / fname
    if key is None:
        if new is None:
            path.unlink()
        elif new == "folder":
            path.unlink()
            path.mkdir()
        elif new == "fifo":  # nobody writes it: a blocking read would wait for ever
            path.unlink()
            os.mkfifo(path)
        elif new == "device":  # a node of /dev/zero made here, never the machine's own
            path.unlink()
            os.mknod(path, 0o644 | stat.S_IFCHR, os.makedev(1, 5))
        elif isinstance(new, tuple):
            path.write_text(path.read_text() + new[1])
        else:
            path.write_bytes(new)
        return dst
    text = path.read_text()
    block = re.search(rf"^\[{re.escape(key)}\]\n(.*?)(?=^\[|\Z)", text, re.S | re.M)
    if isinstance(new, tuple):  # a non-UTF-8 byte in the text
        body = block.group(1).replace(*new)
        path.write_bytes((text[: block.start(1)] + body + text[block.end(1):]).encode("latin-1"))
        return dst
    body = re.sub(r"^value = .*$", f"value = {new}", block.group(1), flags=re.M)
    path.write_text(text[: block.start(1)] + body + text[block.end(1):])
    return dst


def _spoil(src: Path, dst: Path, how) -> Path:
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        how(f)
    return dst


def _replace(name, **kw):
    def how(f):
        del f[name]
        f.create_dataset(name, **kw)
    return how


def _set_attr(key, value):
    def how(f):
        f.attrs[key] = value
    return how


def _hostile(root: Path, n: int) -> dict:
    """Run files that point elsewhere or declare what no writer makes: the spoils of
    the second campaign. A secret file beside them must never be read."""
    secret = root / "secret.txt"
    secret.write_bytes(b"root:x:0:0:secret\n" * (n // 2))
    with h5py.File(root / "elsewhere.h5", "w") as g:
        g["x"] = np.zeros(n)
    layout = h5py.VirtualLayout(shape=(n,), dtype="f8")
    layout[:] = h5py.VirtualSource(str(root / "elsewhere.h5"), "x", shape=(n,))

    def every_channel_empty(f):
        for name in ("theta1", "theta2", "u_shunt", "force", "dac1", "dac2", "exc1", "exc2",
                     "current1", "current2"):
            _replace(name, data=np.zeros(0))(f)

    def zeros_of_2_25(f):  # 10 channels of 2**25 samples in a file of about 650 KB
        for name in ("theta1", "theta2", "u_shunt", "force", "dac1", "dac2", "exc1", "exc2",
                     "current1", "current2"):
            _replace(name, shape=(2**25,), dtype="i1", chunks=(2**20,), compression="gzip",
                     fillvalue=0)(f)
            f[name][:2**20] = 0  # one chunk stored; the others are the fill value

    def experiment(text):
        return _set_attr("experiment", text)

    return {
        "external-storage.h5": _replace("theta1", shape=(n,), dtype="f8",
                                        external=[(str(secret), 0, n * 8)]),
        "external-urandom.h5": _replace("theta1", shape=(n,), dtype="f8",
                                        external=[("/dev/urandom", 0, n * 8)]),
        "external-link.h5": lambda f: (f.__delitem__("theta1"), f.__setitem__(
            "theta1", h5py.ExternalLink(str(root / "elsewhere.h5"), "x"))),
        "empty-dataspace.h5": _replace("theta1", data=h5py.Empty("<i2")),
        "soft-link.h5": lambda f: (f.__delitem__("theta1"), f.__setitem__(
            "theta1", h5py.SoftLink("/theta2"))),
        "virtual.h5": lambda f: (f.__delitem__("theta1"),
                                 f.create_virtual_dataset("theta1", layout)),
        "lzf.h5": _replace("theta1", data=np.zeros(n), compression="lzf"),
        "big-chunk.h5": _replace("theta1", data=np.zeros(n), chunks=(2**22,), maxshape=(None,)),
        "gzip-zeros.h5": zeros_of_2_25,
        "array-schema.h5": _set_attr("schema", np.array([b"tmd-run", b"tmd-run"])),
        "array-reason.h5": _set_attr("reason", np.array([1.0, 2.0])),
        "number-backend.h5": _set_attr("backend", 3),
        "deep-experiment.h5": experiment("[" * 100_000 + "]" * 100_000),
        "deep-but-parsed.h5": experiment('{"a": ' + "[" * 40 + "]" * 40 + "}"),
        "huge-int-experiment.h5": experiment('{"x": ' + "9" * 5000 + "}"),
        "string-experiment.h5": experiment('"nperseg"'),
        "list-timing.h5": _set_attr("timing", "[]"),
        "null-controller.h5": _set_attr("controller", "null"),
        "number-saturation.h5": _set_attr("saturation", "3"),
        "list-nonidealities.h5": _set_attr("nonidealities", "[1, 2]"),
        "nan-timing.h5": _set_attr("timing", '{"period_p50": NaN}'),
        "inf-experiment.h5": experiment('{"rms": Infinity}'),
        "nperseg-abc.h5": experiment('{"nperseg": "abc"}'),
        "nperseg-negative.h5": experiment('{"nperseg": -5}'),
        "nperseg-zero.h5": experiment('{"nperseg": 0}'),
        "nperseg-null.h5": experiment('{"nperseg": null}'),
        "bandwidth-x.h5": experiment('{"nperseg": 256, "bandwidth_hz": "x"}'),
        "negative-scale.h5": lambda f: f["theta2"].attrs.__setitem__(
            "scale", np.array([6.28, -2000.0])),
        "inf-scale.h5": lambda f: f["theta2"].attrs.__setitem__("scale", np.array([np.inf, 1.0])),
        "zero-samples.h5": every_channel_empty,
        "hash-number.h5": _set_attr("params_sha256", '{"tmd.toml": 3}'),
    }


def test_a_hostile_run_file_reads_no_other_file(world, tmp_path):
    """The external-storage run names a secret file; refusing it leaves no viewing copy
    (the first campaign found the secret's bytes in the .rrd beside the run, as θ1)."""
    for name in ("external-storage.h5", "external-urandom.h5", "external-link.h5",
                 "virtual.h5"):
        path = world["files"][name]
        code, _, err = _run(["view", "--print", str(path)])
        assert code == 2 and "a run file holds its own data" in err, err
        assert not path.with_suffix(".rrd").exists()


def _make_files(root: Path, good: Path) -> dict:
    """Every file a case names, made from the good run `good`."""
    files = {"good.h5": good}
    (root / "notes.txt").write_text("not a run\n")
    files["notes.txt"] = root / "notes.txt"
    (root / "text.rrd").write_text("this is text, not a recording\n")
    files["text.rrd"] = root / "text.rrd"
    shutil.copy(good, root / "text-beside.h5")
    (root / "text-beside.rrd").write_text("text\n")
    files["text-beside.h5"] = root / "text-beside.h5"
    (root / "folder.h5").mkdir()
    files["folder.h5"] = root / "folder.h5"
    (root / "empty.h5").write_bytes(b"")
    files["empty.h5"] = root / "empty.h5"
    data = good.read_bytes()
    (root / "truncated.h5").write_bytes(data[: len(data) // 3])
    files["truncated.h5"] = root / "truncated.h5"
    (root / "garbage.h5").write_bytes(np.random.default_rng(1).bytes(9000))
    files["garbage.h5"] = root / "garbage.h5"
    with h5py.File(root / "foreign.h5", "w") as f:
        f["x"] = np.arange(10.0)
    files["foreign.h5"] = root / "foreign.h5"
    with h5py.File(good) as f:
        n = f["theta1"].shape[0]
    spoils = {
        "old-schema.h5": _set_attr("schema_version", 1),
        "no-channel.h5": lambda f: f.__delitem__("theta2"),
        "no-attribute.h5": lambda f: f.attrs.__delitem__("timing"),
        "string-rate.h5": _set_attr("sample_rate", "fast"),
        "zero-rate.h5": _set_attr("sample_rate", 0.0),
        "nan-rate.h5": _set_attr("sample_rate", np.nan),
        "huge-rate.h5": _set_attr("sample_rate", 1e300),
        # 1e9 samples of float64 (7.45 GiB) declared in a file of a few KB
        "crafted.h5": _replace("theta1", shape=(10**9,), dtype="f8", chunks=(2**16,)),
        "crafted-below-limit.h5": _replace("theta1", shape=(2**24,), dtype="f8",
                                           chunks=(2**16,)),
        "too-long.h5": _replace("theta1", shape=(2**27,), dtype="i1", chunks=(2**16,),
                                fillvalue=0),
        "ragged.h5": _replace("theta1", data=np.zeros(n + 1)),
        "2d.h5": _replace("theta1", data=np.zeros((n, 2))),
        "text-channel.h5": _replace("theta1", data=np.array([b"x"] * n)),
        "group-channel.h5": lambda f: (f.__delitem__("theta1"), f.create_group("theta1")),
        "bad-scale.h5": lambda f: f["theta2"].attrs.__setitem__("scale", np.array([1.0, 0.0])),
        "bad-json.h5": _set_attr("experiment", "{not json"),
        "bad-seed.h5": _set_attr("seed", "zero"),
        "bad-valid.h5": _set_attr("valid", "yes"),
    }
    spoils.update(_hostile(root, n))
    for name, how in spoils.items():
        files[name] = _spoil(good, root / name, how)
    os.mkfifo(root / "fifo.h5")  # reading it would wait for a writer for ever
    files["fifo.h5"] = root / "fifo.h5"
    os.mkfifo(root / "unread.json")  # nobody reads it: a JSON there is refused up front
    files["unread.json"] = root / "unread.json"
    # a flipped byte in a channel's data: Fletcher-32 catches it
    flipped = bytearray(data)
    with h5py.File(good) as f:
        offset = f["force"].id.get_chunk_info(0).byte_offset
    flipped[offset + 10] ^= 0xFF
    (root / "flipped-bytes.h5").write_bytes(bytes(flipped))
    files["flipped-bytes.h5"] = root / "flipped-bytes.h5"
    return files


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """The files and folders the cases name, made once: a good run recorded on the
    virtual rig (a 2 s static test), its viewing copy, and every spoiled variant."""
    root = tmp_path_factory.mktemp("cases")
    runs = root / "good-runs"
    runs.mkdir()
    code, _, err = _run(["identify", "stiffness", "--period", "1", "--runs", str(runs),
                         "--json", str(root / "good.json")])
    assert code == 0, err
    (good,) = runs.glob("*.h5")
    assert good.with_suffix(".rrd").is_file()
    return {"root": root, "files": _make_files(root, good), "params": {}}


def _run(argv):
    """`tmd argv` in this process: (exit status, stdout, stderr); an exception is a
    traceback and fails the case."""
    proc = run_tmd(*argv)
    return proc.returncode, proc.stdout, proc.stderr


def _argv(command: str, world, tmp: Path) -> list[str]:
    def sub(m):
        kind, _, name = m.group(1).partition(":")
        if kind == "out":
            return str(tmp / "out.json")
        if kind == "runs":
            return str(tmp / "runs")
        if kind == "dir":
            return str(tmp)
        if kind == "empty":
            return ""
        if kind == "file":
            return str(world["files"][name])
        if kind == "params":
            cache = world["params"]
            if name not in cache:
                cache[name] = _edit_params(world["root"] / f"params-{name}", name)
            return str(cache[name])
        raise KeyError(kind)

    return [re.sub(r"\{([^}]+)\}", sub, word) for word in command.split()]


def check_case(command, code, fragment, world, tmp):
    (tmp / "runs").mkdir()
    argv = _argv(command, world, tmp)
    got, out, err = _run(argv)
    assert "Traceback" not in out + err
    assert got == code, f"tmd {' '.join(argv)}: exit {got}, expected {code}\n{err}"
    assert fragment in err, f"tmd {' '.join(argv)}: {fragment!r} not in\n{err}"
    if code == 2:
        lines = [line for line in err.splitlines() if "error:" in line]
        assert len(lines) == 1 and lines[0].startswith("tmd: error: "), err
        assert not (tmp / "out.json").exists()
        assert not list((tmp / "runs").iterdir()), "a run was recorded before the refusal"


_SHORT = {STUDY_P: "study-passive", STUDY_A: "study-active", FRF: "frf", STIFF: "stiffness",
          STATIC: "static-torque", TORQUE: "torque", CHECK: "ebox-check", RIG: ""}


def _id(case):
    command = case[0]
    for base, short in _SHORT.items():
        command = command.replace(base, short)
    return command.replace(" ", "_") or "(nothing)"


@pytest.mark.parametrize("command,code,fragment", CASES, ids=[_id(c) for c in CASES])
def test_case(command, code, fragment, world, tmp_path):
    check_case(command, code, fragment, world, tmp_path)


def test_the_table_holds_every_campaign_case():
    """About 240 cases in the campaign, plus the new options."""
    assert len(CASES) >= 240
    assert len({c[0] for c in CASES}) == len(CASES), "a case is listed twice"
