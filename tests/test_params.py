"""Loading and validating parameter files: one test per kind of error."""

import math
import re

import pytest

from tmd.params import ParamsError, load_params


def _edit(path, key, field, new):
    """Replace `field = ...` inside table [key] of a TOML file."""
    text = path.read_text()
    block = re.search(rf"^\[{re.escape(key)}\]\n(.*?)(?=^\[|\Z)", text, re.S | re.M)
    assert block, f"no table {key} in {path}"
    body = block.group(1)
    if new is None:
        new_body = re.sub(rf"^{field} = .*\n", "", body, flags=re.M)
    else:
        new_body = re.sub(rf"^{field} = .*$", f"{field} = {new}", body, flags=re.M)
    path.write_text(text[: block.start(1)] + new_body + text[block.end(1):])


def test_thesis_parameters_load():
    p = load_params()
    assert p.tmd.I2 == 2.51e-6
    assert p.gain == pytest.approx(0.5 * 0.0439, rel=1e-15)
    assert p.pato["k_rod"].section == "2.1.3"
    assert len(p.files) == 6


def test_missing_key(params_dir):
    path = params_dir / "pato.toml"
    path.write_text(re.sub(r"^\[I1\]\n.*?(?=^\[)", "", path.read_text(), flags=re.S | re.M))
    with pytest.raises(ParamsError, match=r"pato\.toml: required key 'I1' is missing"):
        load_params(params_dir)


def test_missing_value_field(params_dir):
    _edit(params_dir / "tmd.toml", "k1", "value", None)
    with pytest.raises(ParamsError, match=r"tmd\.toml: key 'k1' has no 'value'"):
        load_params(params_dir)


def test_wrong_type(params_dir):
    _edit(params_dir / "tmd.toml", "k_rod", "value", '"0.26"')
    with pytest.raises(ParamsError, match=r"tmd\.toml: key 'k_rod': value must be a number, got '0\.26'"):
        load_params(params_dir)


def test_wrong_integer_type(params_dir):
    _edit(params_dir / "ebox.toml", "adc_bits", "value", "24.5")
    with pytest.raises(ParamsError, match=r"ebox\.toml: key 'adc_bits': value must be an integer, got 24\.5"):
        load_params(params_dir)


def test_nan(params_dir):
    _edit(params_dir / "actuators.toml", "Ke", "value", "nan")
    with pytest.raises(ParamsError, match=r"actuators\.toml: key 'Ke': value must be finite, got nan"):
        load_params(params_dir)


def test_inf(params_dir):
    _edit(params_dir / "payload.toml", "f0", "value", "inf")
    with pytest.raises(ParamsError, match=r"payload\.toml: key 'f0': value must be finite, got inf"):
        load_params(params_dir)


def test_non_positive_inertia(params_dir):
    _edit(params_dir / "tmd.toml", "I2", "value", "-2.51e-6")
    with pytest.raises(ParamsError, match=r"tmd\.toml: key 'I2': value must be positive \[kg m\^2\], got -2\.51e-06"):
        load_params(params_dir)


def test_non_positive_stiffness(params_dir):
    _edit(params_dir / "pato.toml", "k_rod", "value", "0.0")
    with pytest.raises(ParamsError, match=r"pato\.toml: key 'k_rod': value must be positive \[N m/rad\], got 0\.0"):
        load_params(params_dir)


def test_non_positive_sample_rate(params_dir):
    _edit(params_dir / "ebox.toml", "sample_rate", "value", "0.0")
    with pytest.raises(ParamsError, match=r"ebox\.toml: key 'sample_rate': value must be positive \[Hz\], got 0\.0"):
        load_params(params_dir)


def test_negative_damping(params_dir):
    _edit(params_dir / "tmd.toml", "d2", "value", "-1e-5")
    with pytest.raises(ParamsError, match=r"tmd\.toml: key 'd2': value must be non-negative"):
        load_params(params_dir)


def test_non_positive_optional_inertia(params_dir):
    _edit(params_dir / "actuators.toml", "I_motor", "value", "-1e-6")
    with pytest.raises(ParamsError, match=r"actuators\.toml: key 'I_motor': value must be positive"):
        load_params(params_dir)


def test_wrong_unit(params_dir):
    _edit(params_dir / "tmd.toml", "I1", "unit", '"g cm^2"')
    with pytest.raises(ParamsError, match=r"tmd\.toml: key 'I1': unit must be 'kg m\^2', got 'g cm\^2'"):
        load_params(params_dir)


def test_missing_file(params_dir):
    (params_dir / "ebox.toml").unlink()
    with pytest.raises(ParamsError, match=r"ebox\.toml: parameter file is missing"):
        load_params(params_dir)


def test_invalid_toml(params_dir):
    (params_dir / "pato.toml").write_text("[I1\nvalue = 1\n")
    with pytest.raises(ParamsError, match=r"pato\.toml: not valid TOML"):
        load_params(params_dir)


def test_missing_directory(tmp_path):
    with pytest.raises(ParamsError, match="does not exist"):
        load_params(tmp_path / "nowhere")


def test_replace_validates():
    p = load_params()
    assert p.replace("tmd", I2=2.4e-6).tmd.I2 == 2.4e-6
    assert p.tmd.I2 == 2.51e-6  # the original is untouched
    with pytest.raises(ParamsError, match="'I2': value must be positive"):
        p.replace("tmd", I2=-1.0)
    with pytest.raises(ParamsError, match="value must be finite"):
        p.replace("tmd", k_rod=math.nan)
    with pytest.raises(ParamsError, match="no parameter 'I3'"):
        p.replace("tmd", I3=1.0)


@pytest.mark.parametrize("fname,key,value,bounds", [
    ("tmd.toml", "I2", "1e300", r"\[1e-10, 1000\] kg m\^2"),
    ("tmd.toml", "I2", "1e-300", r"\[1e-10, 1000\] kg m\^2"),
    ("ebox.toml", "sample_rate", "1e308", r"\[10, 100000\] Hz"),
    ("ebox.toml", "sample_rate", "1e-300", r"\[10, 100000\] Hz"),
    ("pato.toml", "m", "1e300", r"\[1e-06, 10000\] kg"),  # a key beyond the schema
    ("rig.toml", "encoder_counts", "10000000000000", r"\[1, 2147483647\] counts/rev"),
])
def test_implausible_values_name_the_range(params_dir, fname, key, value, bounds):
    _edit(params_dir / fname, key, "value", value)
    with pytest.raises(ParamsError, match=rf"{re.escape(fname)}: key '{key}': .* is outside the "
                                          rf"plausible range {bounds}"):
        load_params(params_dir)


def test_every_thesis_value_is_plausible():
    """The ranges hold the thesis's rig with room on both sides (a factor 10 at least)."""
    from tmd.params import plausible_range

    p = load_params()
    for name in ("pato", "payload", "tmd", "actuators", "ebox", "rig"):
        for key, q in getattr(p, name).items():
            lo, hi = plausible_range(q.unit, name, key)
            if q.unit != "bit":  # 24 bits of at most 32
                assert abs(q.value) <= hi / 10, (name, key)
                assert lo <= 0 or q.value >= 10 * lo, (name, key)


def test_not_utf8(params_dir):
    (params_dir / "tmd.toml").write_bytes(b"# caf\xe9\n" + (params_dir / "tmd.toml").read_bytes())
    with pytest.raises(ParamsError, match=r"tmd\.toml: not valid TOML: not UTF-8 text"):
        load_params(params_dir)
