"""Bad input is refused with a message naming the field, before any compute starts."""

from __future__ import annotations

import pytest

from mjx_biped import cli, config, runtime


@pytest.fixture
def no_compute(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("compute started before the input was validated")

    monkeypatch.setattr(runtime, "configure", boom)


@pytest.mark.parametrize("args,needle", [
    (["--set", "ga.population=abc"], "ga.population: expected int"),
    (["--set", "ga.population=2.5"], "ga.population: expected int"),
    (["--set", "sim.lifetime=-1"], "sim.lifetime: -1.0 is out of range (0.0, 600.0]"),
    (["--set", "ga.preset=fancy"], "ga.preset: 'fancy' is not one of paper, original"),
    (["--set", "ga.popsize=10"], "ga.popsize: unknown config key"),
    (["--set", "population=10"], "did you mean ga.population"),
    (["--set", "ga.crossover=two_point"], "ga.crossover"),
    (["--set", "novalue"], "expected KEY=VALUE"),
    (["--runs", "0"], "runs: 0 is out of range [1, 100000]"),
    (["--seed", "-4"], "seed: -4 is out of range"),
    (["--set", "ga.p_mutation_only=0.9"], "ga.p_mutation_only + ga.p_crossover_only"),
    (["--set", "ga.population=5"], "ga.population: 5 is out of range [8, 1000000] with ga.parent_fraction 0.2"),
    (["--set", "ga.parent_fraction=0.001"], "ga.parent_fraction: 0.001 x ga.population 150 gives fewer than 2 parents"),
    (["--set", "sim.friction=0"], "sim.friction: 0.0 is out of range (0.0, inf]"),
    (["--set", "controller.force_min=800"], "controller.force_min: 800.0 is out of range [0, controller.force_max = 750.0]"),
    (["--set", "controller.speed=1e300"], "controller.speed: 1e+300 is out of range (0.0, 1000.0]"),
])
def test_bad_values_exit_nonzero_naming_the_field(no_compute, capsys, args, needle):
    assert cli.main(["evolve", "configs/def.toml", *args, "--out", "/nonexistent/x"]) == 2
    assert needle in capsys.readouterr().err


def test_missing_and_corrupt_files(no_compute, tmp_path, capsys):
    assert cli.main(["evolve", str(tmp_path / "nope.toml")]) == 2
    assert "not found" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[ga\npopulation = ")
    assert cli.main(["evolve", str(bad)]) == 2
    assert "cannot parse" in capsys.readouterr().err
    typed = tmp_path / "typed.toml"
    typed.write_text('[sim]\nlifetime = "long"\n')
    assert cli.main(["evolve", str(typed)]) == 2
    assert "sim.lifetime: expected float" in capsys.readouterr().err


def test_cli_flags_are_validated_by_argparse(no_compute, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["evolve", "configs/def.toml", "--runs", "many"])
    assert e.value.code == 2 and "--runs" in capsys.readouterr().err


def test_corrupt_or_foreign_checkpoint(tmp_path, capsys):
    from mjx_biped import store

    out = tmp_path / "exp"
    out.mkdir()
    (out / "checkpoint.npz").write_bytes(b"not a zip file")
    cfg = config.load("configs/def.toml")
    with pytest.raises(store.CheckpointError, match="not a readable mjx_biped checkpoint"):
        store.load_checkpoint(out / "checkpoint.npz", cfg)
    import numpy as np

    np.savez(out / "checkpoint.npz", format=np.array("someone-else/3"))
    with pytest.raises(store.CheckpointError, match="format 'someone-else/3'"):
        store.load_checkpoint(out / "checkpoint.npz", cfg)
    assert cli.main(["evolve", "configs/def.toml", "--out", str(tmp_path / "none"), "--resume"]) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_presets_resolve_every_named_difference():
    p, o = config.resolve(), config.resolve(overrides={"ga.preset": "original"})
    assert (p.ga.elite_fraction, o.ga.elite_fraction) == (0.2, 0.15)
    assert (p.ga.crossover, o.ga.crossover) == ("single_point", "uniform")
    assert (p.ga.init_sigma_mode, o.ga.init_sigma_mode) == ("fixed", "per_run_centre")
    # A single difference can be ablated on top of a preset.
    a = config.resolve(overrides={"ga.preset": "original", "ga.crossover": "single_point"})
    assert a.ga.crossover == "single_point" and a.ga.elite_fraction == 0.15
    assert config.from_dict(o.to_dict()) == o


def test_configs_travel_as_package_data():
    """The condition configs live in the package (a non-editable install can run `reproduce`), and the
    package-data pattern in pyproject.toml covers every one of them."""
    import fnmatch
    from pathlib import Path
    import tomllib
    from importlib import resources

    from mjx_biped import protocol

    shipped = sorted(p.name for p in (resources.files("mjx_biped") / "configs").iterdir() if p.name.endswith(".toml"))
    assert {"def.toml", "sq.toml", "bt.toml", "sq-p.toml", "bt-r.toml", "quick.toml"} <= set(shipped)
    assert protocol.CONFIG_DIR.parent == Path(protocol.__file__).resolve().parent
    patterns = tomllib.loads(Path("pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["mjx_biped"]
    assert all(any(fnmatch.fnmatch(f"configs/{n}", p) for p in patterns) for n in shipped)
