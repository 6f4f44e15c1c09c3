"""One default per setting: what ``--help`` says, what argparse applies, what the Python
API's signatures and ``TuneRequest`` hold, and what the README and the book state are
the same."""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
from pathlib import Path

import pytest

import tmd
from tmd import study
from tmd.cli import build_parser
from tmd.tuning import RIG_UNCERTAINTY, Safety, TuneRequest, plan_tuning
from tmd.vocabulary import DEFAULT_PROTOCOL

ROOT = Path(__file__).resolve().parent.parent
REQUEST = {f.name: f.default for f in dataclasses.fields(TuneRequest)}


def options():
    """(command path, argparse action) of every option of every command."""
    def walk(parser, path):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    yield from walk(sub, path + (name,))
            elif action.option_strings:
                yield path, action
    return list(walk(build_parser(), ()))


def option(path: tuple, flag: str):
    return next(a for p, a in options() if p == path and flag in a.option_strings)


def help_default(action) -> str | None:
    """The value a help text names as the default: '(default 15)', '(default: rest-5s)'."""
    m = re.search(r"\(default:? ([^\s;,)]+)", action.help or "")
    return m.group(1).rstrip(":") if m else None


def _same(value, text: str) -> bool | None:
    """Whether `text` states `value`; None where it is words ('half the limit')."""
    if isinstance(value, bool) or value is None or isinstance(value, Path):
        return None
    if isinstance(value, (int, float)):
        try:
            return float(text) == pytest.approx(float(value))
        except ValueError:
            return None
    return str(value) == text


def test_every_default_a_help_names_is_the_one_applied():
    checked, wrong = 0, []
    for path, action in options():
        text = help_default(action)
        if text is None:
            continue
        value = action.default
        if value is None and path == ("tune",):  # the request resolves it
            value = REQUEST.get(action.dest)
        same = _same(value, text)
        if same is None:
            continue
        checked += 1
        if not same:
            wrong.append((" ".join(path), action.option_strings[-1], text, value))
    assert not wrong
    assert checked >= 20  # the check sees the defaults it is meant to


def test_the_check_sees_a_help_that_disagrees():
    action = argparse.Action(["--grid"], "grid", default=61, help="N points (default 41)")
    assert _same(action.default, help_default(action)) is False


def test_the_command_line_and_the_python_api_share_their_defaults():
    tune = {a.dest: a.default for p, a in options() if p == ("tune",)}
    shared = [k for k in REQUEST if k in tune and tune[k] is not None]
    assert len(shared) >= 8, shared
    for key in shared:
        assert tune[key] == REQUEST[key], key
    assert option(("tune",), "--criterion").default is None  # TuneRequest's then applies
    for fn in (study.passive_study, study.active_study):
        params = inspect.signature(fn).parameters
        assert params["protocol"].default == DEFAULT_PROTOCOL
        assert params["grid"].default == option(("study",), "--grid").default
    assert option(("study",), "--protocol").default == DEFAULT_PROTOCOL == REQUEST["protocol"]
    assert inspect.signature(study.passive_study).parameters["criterion"].default == "d2"
    assert inspect.signature(study.active_study).parameters["criterion"].default == "mean"


def _text(name: str) -> str:
    return " ".join((ROOT / name).read_text().split())  # one line: a claim may wrap


def _disturbance_share() -> str:
    """The default disturbance as a share of the drive limit, in words."""
    params = tmd.load_params()
    share = plan_tuning(TuneRequest(freq=30.0), params).disturbance / params.drive_limit_V
    return {0.5: "half"}.get(round(share, 6), f"{share:g}")


#: What the README and the book say a default is, and the code's value: (file, pattern
#: whose group 1 is the stated value, the value in the code as the prose writes it).
STATED = [
    ("README.md", r"`--method (\w+)` \(the default\)", REQUEST["method"]),
    ("README.md", r"The default criterion is `([\w-]+)`", REQUEST["criterion"]),
    ("book/guide.md", r"The default method, `(\w+)`", REQUEST["method"]),
    ("book/guide.md", r"`--rig (\w+)` \(the default of `tmd identify`\)",
     option(("identify", "frf"), "--rig").default),
    ("book/guide.md", r"`--max-miss-rate` \(([0-9.]+) % by default\)",
     f"{100 * option(('ebox', 'check'), '--max-miss-rate').default:g}"),
    ("book/guide.md", r"default on a rig `([0-9. ]+)`", " ".join(f"{v:g}" for v in RIG_UNCERTAINTY)),
    ("book/notebooks/energy-grid.md", r"the default protocol \(from rest, a (\d+) s run",
     re.fullmatch(r"rest-(\d+)s", DEFAULT_PROTOCOL).group(1)),
    ("book/api/index.md", r"DEFAULT_PROTOCOL` \(`([\w-]+)`\)", DEFAULT_PROTOCOL),
    ("README.md", r"\(`--disturbance V`, default (\w+) their range\)", _disturbance_share()),
    ("README.md", r"effective stiffness above ([0-9.]+) I2 \(2 pi F\)\^2",
     inspect.signature(Safety).parameters["stiffness_margin"].default),
    ("book/chapter-4.md", r"on a rig by default \$I_2\$ and \$K_\{rod\}\$ within ±(\d+) %",
     f"{100 * RIG_UNCERTAINTY[0]:g}"),
    ("book/chapter-4.md", r"within ±(\d+) %, and one more sample of delay",
     f"{100 * RIG_UNCERTAINTY[2]:g}"),
]


@pytest.mark.parametrize("name, pattern, value", STATED, ids=[s[1][:30] for s in STATED])
def test_the_defaults_the_prose_states_are_the_codes(name, pattern, value):
    m = re.search(pattern, _text(name))
    assert m, f"{name} no longer says {pattern!r}: update the claim here"
    assert m.group(1) == str(value)


def test_every_option_the_prose_calls_the_default_is():
    """Wherever the README or the book writes '`--opt VALUE` (the default)', some command's
    --opt defaults to VALUE."""
    found = 0
    for page in [ROOT / "README.md", *sorted((ROOT / "book").rglob("*.md"))]:
        for flag, value in re.findall(r"`(--[\w-]+) ([\w.-]+)` \(the default", _text(
                str(page.relative_to(ROOT)))):
            found += 1
            defaults = {str(a.default) for _, a in options() if flag in a.option_strings}
            defaults |= {str(REQUEST[k]) for k in REQUEST if f"--{k.replace('_', '-')}" == flag}
            assert value in defaults, (page.name, flag, value, defaults)
    assert found >= 1
