"""Property: any value of any numeric option gives a result or one clear error.

Hypothesis feeds each numeric option of `study`, `identify` and `ebox check` finite
and non-finite values (NaN, +-inf, the extremes of float64, subnormals, zero and
ordinary numbers); the command must exit 0 (or 1 where a command's status says the
run was not valid), or exit 2 with exactly one ``tmd: error:`` line, and never raise.
The commands run in this process on tiny settings (a 3 x 3 steady-state grid, 8-16 s
records, a 0.1 s bus check): a value an option takes runs quickly. Options that set
a run's length draw their accepted values from short lengths only, and their
refused ones from everywhere else. Examples are derandomized (the same ones every
run) and have no deadline: the verdict does not depend on this machine's load.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from test_cases import CHECK, FRF, STATIC, STIFF, STUDY_A, STUDY_P, TORQUE, _run

EXAMPLES = 12
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])

ANY = st.floats(allow_nan=True, allow_infinity=True)
NON_FINITE = st.sampled_from([float("nan"), float("inf"), float("-inf"), -float("nan")])
EXTREME = st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 1.7976931348623157e308,
                           -1.7976931348623157e308, 1e-300, 1e300])
VALUE = st.one_of(ANY, NON_FINITE, EXTREME, st.floats(-100, 100))


def length(short_lo: float, short_hi: float):
    """A run length: anything outside a short range, and short lengths inside it."""
    return st.one_of(NON_FINITE, EXTREME, st.floats(max_value=short_lo, allow_nan=False),
                     st.floats(min_value=1e5, allow_nan=False),
                     st.floats(short_lo, short_hi))


# (command, option, how many values, strategy)
OPTIONS = [
    (STUDY_P, "--freq", 1, VALUE),
    (STUDY_P, "--amplitude", 1, VALUE),
    (STUDY_P, "--k-rod-range", 2, VALUE),
    (STUDY_P, "--d2-range", 2, VALUE),
    (STUDY_A, "--Kp2-range", 2, VALUE),
    (STUDY_A, "--D2-range", 2, VALUE),
    (STUDY_A, "--k-rod", 1, VALUE),
    (STUDY_A, "--d2", 1, VALUE),
    (STUDY_A, "--grid", 1, st.one_of(st.integers(max_value=0), st.integers(1, 5),
                                     st.integers(min_value=10**5))),
    (FRF, "--Kp2", 1, VALUE),
    (FRF, "--D2", 1, VALUE),
    (FRF, "--rms", 1, VALUE),
    (FRF, "--resolution", 1, st.one_of(NON_FINITE, EXTREME, st.floats(min_value=2.0))),
    (FRF, "--bandwidth", 1, VALUE),
    (FRF, "--max-saturation", 1, VALUE),
    (FRF, "--duration", 1, length(1e-3, 10.0)),
    (FRF, "--seed", 1, st.integers()),
    (STIFF, "--current", 1, VALUE),
    (STATIC, "--period", 1, length(1e-3, 2.0)),
    (TORQUE, "--tolerance", 1, VALUE),
    (TORQUE, "--bandwidth", 1, VALUE),
    (CHECK, "--seconds", 1, length(1e-3, 0.15)),
    (CHECK, "--max-miss-rate", 1, VALUE),
]


def _fmt(v) -> str:
    return repr(v) if isinstance(v, float) else str(v)


@pytest.mark.parametrize("command,option,count,values", OPTIONS,
                         ids=[f"{c.split(' --')[0].replace(' ', '-')}{o}" for c, o, _, _ in OPTIONS])
def test_any_value_gives_a_result_or_one_clear_error(command, option, count, values,
                                                     slow_watchdog):
    @SETTINGS
    @given(st.lists(values, min_size=count, max_size=count))
    def prop(vals):
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            (tmp / "runs").mkdir()
            argv = (command.replace("{out}", str(tmp / "out.json"))
                    .replace("{runs}", str(tmp / "runs")).split())
            argv += [option, *map(_fmt, vals)]
            code, out, err = _run(argv)
            assert "Traceback" not in out + err
            errors = [line for line in err.splitlines() if "error:" in line]
            if code == 2:
                assert len(errors) == 1 and errors[0].startswith("tmd: error: "), err
            elif code == 1:  # a run recorded but not valid (saturated, missed cycles) says so
                assert argv[0] in ("identify", "ebox"), (argv, out, err)
                assert "not valid" in (out + err).lower() or "aborted" in out + err, (out, err)
            else:
                assert code == 0 and not errors, (argv, code, err)

    prop()
