"""Whatever a stopped or refused command tells the user to run next works when run."""

from __future__ import annotations

import re
import shlex

import pytest

from conftest import TINY
from mjx_biped import cli
from mjx_biped.physics import backend
from mjx_biped.storage import runs

TINY_SET = [a for k, v in TINY.items() for a in ("--set", f"{k}={str(v).lower() if isinstance(v, bool) else v}")]


def _no_evosax(name):
    from importlib import metadata

    if name == "evosax":
        raise metadata.PackageNotFoundError(name)
    return "0"


EXTRAS = {"warp": (["--set", "sim.impl=warp"], "sim.impl: 'warp' needs warp-lang"),
          "evosax": (["--set", "ga.strategy=CMA_ES"], "ga.strategy: 'CMA_ES' needs evosax, an optional extra")}


@pytest.mark.parametrize("extra", sorted(EXTRAS))
@pytest.mark.parametrize("command", [
    ["evolve", "configs/quick.toml"],
    ["reproduce", "--scale", "tiny"],
    ["sweep", "configs/quick.toml", "--grid", "ga.population=10,12"],
])
def test_a_command_refused_for_a_missing_extra_leaves_nothing_that_blocks_it(tmp_path, monkeypatch, capsys, command,
                                                                             extra):
    """Refused for warp-lang or evosax before anything is written: once it is installed, the same command is
    not refused for the directory ("not empty; use --resume" / "already holds an experiment")."""
    from mjx_biped.evolution import strategies

    monkeypatch.setattr(backend, "warp_installed", lambda: False)
    monkeypatch.setattr(strategies.metadata, "version", _no_evosax)
    flags, message = EXTRAS[extra]
    out = tmp_path / "out"
    assert cli.main([*command, *flags, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    left = sorted(p.name for p in out.rglob("*")) if out.exists() else []
    assert left in ([], [".lock"]), left  # a free lock file is all a refusal may leave
    assert not runs.holds_experiment(out)


def test_a_stop_before_the_first_checkpoint_continues_with_its_hint(tmp_path, monkeypatch, capsys):
    """Ctrl-C while generation 0 is being built (config.json written, no checkpoint yet): the printed
    command runs the experiment to its end."""
    from mjx_biped.evolution import experiment

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    out = tmp_path / "exp"
    with monkeypatch.context() as m:
        m.setattr(experiment, "_generations", interrupted)
        assert cli.main(["evolve", "configs/def.toml", *TINY_SET, "--out", str(out)]) == cli.EXIT_INTERRUPTED
    assert (out / runs.CONFIG).is_file() and not runs.has_checkpoint(out)
    hint = re.search(r"continue with (mjx-biped .+)$", capsys.readouterr().err.strip()).group(1)
    assert cli.main(shlex.split(hint)[1:]) == 0
    assert runs.read_summary(out)["complete"]
    # evolve --resume agrees with resume DIR (it was refused: "no checkpoint at .../checkpoint.npz")
    again = tmp_path / "again"
    with monkeypatch.context() as m:
        m.setattr(experiment, "_generations", interrupted)
        assert cli.main(["evolve", "configs/def.toml", *TINY_SET, "--out", str(again)]) == cli.EXIT_INTERRUPTED
    capsys.readouterr()
    assert cli.main(["evolve", "configs/def.toml", *TINY_SET, "--out", str(again), "--resume"]) == 0
    assert "holds no checkpoint yet (stopped before the first): starting it from generation 0" in capsys.readouterr().out
    assert runs.read_summary(again)["complete"]
    with monkeypatch.context() as m:  # a plain evolve into such a folder says what it replaces
        m.setattr(experiment, "_generations", interrupted)
        assert cli.main(["evolve", "configs/def.toml", *TINY_SET, "--out", str(tmp_path / "third")]) == 130
        capsys.readouterr()
        assert cli.main(["evolve", "configs/def.toml", *TINY_SET, "--out", str(tmp_path / "third")]) == 130
    assert "holds only the config.json of a run stopped before its first checkpoint: replaced" in capsys.readouterr().out


@pytest.mark.fast
def test_the_install_lines_pin_what_pyproject_pins():
    """An extra's install line is one line that works from a source checkout and for an installed package alike
    (the pinned requirement itself, not ``mjx-biped[extra]``, which names a package PyPI does not hold), and it pins
    the release pyproject.toml's extra pins."""
    import tomllib
    from pathlib import Path

    from mjx_biped.evolution import strategies

    extras = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    assert backend.WARP_INSTALL == f'pip install "{extras["warp"][0]}"'
    assert strategies.INSTALL == f'pip install "{extras["strategies"][0]}"'
