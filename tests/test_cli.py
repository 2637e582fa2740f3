"""Bad input is refused with a message naming the field, before any compute starts."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mjx_biped.evolution import checkpoint
from mjx_biped import cli, config, runtime


@pytest.fixture
def no_compute(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("compute started before the input was validated")

    monkeypatch.setattr(runtime, "configure", boom)


@pytest.mark.fast
@pytest.mark.parametrize("args,needle", [
    (["--set", "ga.population=abc"], "ga.population: expected int"),
    (["--set", "ga.population=2.5"], "ga.population: expected int"),
    (["--set", "sim.lifetime=-1"], "sim.lifetime: -1.0 is out of range (0.0, 600.0]"),
    (["--set", "ga.preset=fancy"], "ga.preset: 'fancy' is not one of paper, original"),
    (["--set", "ga.popsize=10"], "ga.popsize: unknown config key"),
    (["--set", "population=10"], "did you mean ga.population"),
    (["--set", "ga.crossover=two_point"], "ga.crossover"),
    (["--set", "novalue"], "expected KEY=VALUE"),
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


@pytest.mark.fast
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
    # A directory is called one (not "not found"); a JSON config that is not an object is named.
    assert cli.main(["evolve", str(tmp_path)]) == 2
    assert f"config: {str(tmp_path)!r} is a directory (a config file is needed)" in capsys.readouterr().err
    listed = tmp_path / "list.json"
    listed.write_text("[1, 2]")
    for cmd in (["evolve", str(listed)], ["sweep", str(listed), "--grid", "seed=1,2"]):
        assert cli.main(cmd) == 2
        err = capsys.readouterr().err
        assert f"config: {str(listed)!r} holds a JSON list, not an object of config tables" in err, err


def test_a_flat_config_is_its_flattened_dict():
    """config.flat (a sweep flattens every point with it) is flatten(cfg.to_dict()), key order included."""
    for cfg in (config.resolve(), config.load("configs/def-morph.toml"), config.load("configs/sq-r.toml")):
        flat = config.flat(cfg)
        assert list(flat) == list(config.flatten(cfg.to_dict())) and flat == config.flatten(cfg.to_dict())


@pytest.mark.parametrize("argv,needle", [
    (["evolve", "C", "--runs", "many"], "argument --runs: expected int, got 'many'"),
    (["evolve", "C", "--runs", "0"], "argument --runs: 0 is out of range [1, 100000]"),
    (["evolve", "C", "--seed", "-4"], "argument --seed: -4 is out of range [0, 2147483647]"),
    (["evolve", "C", "--max-minutes", "0"], "argument --max-minutes: 0 is out of range (0, inf]"),
    (["evolve", "C", "--max-minutes", "nan"], "argument --max-minutes: 'nan' is not a number"),
    (["resume", "D", "--stall-minutes", "-1"], "argument --stall-minutes: -1 is out of range [0, inf]"),
    (["reproduce", "--scale", "huge"], "argument --scale: 'huge' is not one of paper, smoke, tiny"),
    (["reproduce", "--max-minutes", "-5"], "argument --max-minutes: -5 is out of range (0, inf]"),
    (["sweep", "C", "--runs", "-1"], "argument --runs: -1 is out of range [1, 100000]"),
    (["render", "R", "--seconds", "0"], "argument --seconds: 0.0 is out of range (0.0, 600.0]"),
    (["render", "R", "--frames", "0"], "argument --frames: 0 is out of range [1, 1000]"),
    (["bench-physics", "E", "--top", "0"], "argument --top: 0 is out of range [1, inf]"),
    (["bench-physics", "E", "--lifetime", "inf"], "argument --lifetime: inf is not a finite number"),
    (["evaluate", "R", "--trials", "1"], "argument --trials: 1 is out of range [2, 1000000]"),
    (["evaluate", "R", "--noise", "4"], "argument --noise: 4 is out of range [0, 3.2] rad"),
    (["evaluate", "R", "--seed", "-1"], "argument --seed: -1 is out of range"),
    (["evaluate", "R", "--terrain-seed", "x"], "argument --terrain-seed: expected int"),
    (["evaluate", "R", "--lifetime", "700"], "argument --lifetime: 700.0 is out of range (0.0, 600.0]"),
    (["evaluate", "R", "--impl", "ode"], "argument --impl: 'ode' is not one of auto, jax, warp"),
    (["score", "G", "--body", "def", "--leg", "3"], "argument --leg: 3.0 is out of range [1.0, 2.0]"),
    (["score", "G", "--body", "def", "--lifetime", "-2"], "argument --lifetime: -2.0 is out of range"),
    (["bench", "--bodies", "dog"], "argument --bodies: 'dog' is not one of def, sq, bt"),
    (["bench", "--batches", "150", "0"], "argument --batches: 0 is out of range [1, inf]"),
    (["bench", "--steps", "-3"], "argument --steps: -3 is out of range [1, 1200000]"),
    # An empty path would name the working directory (reproduce, analyze) or fall back to the default.
    (["evolve", "configs/def.toml", "--out", ""], "argument --out: '' is an empty path"),
    (["evolve", "configs/def.toml", "--preload", " "], "argument --preload: ' ' is an empty path"),
    (["evolve", ""], "argument config: '' is an empty path"),
    (["resume", ""], "argument dir: '' is an empty path"),
    (["reproduce", "--out", ""], "argument --out: '' is an empty path"),
    (["sweep", "configs/sq.toml", "--grid", "seed=1,2", "--out", ""], "argument --out: '' is an empty path"),
    (["analyze", ""], "argument dir: '' is an empty path"),
    (["render", "R", "--out", ""], "argument --out: '' is an empty path"),
    (["export-body", "R", "--out", ""], "argument --out: '' is an empty path"),
    (["evaluate", "R", "--out", ""], "argument --out: '' is an empty path"),
    (["score", "G", "--body", "def", "--out", ""], "argument --out: '' is an empty path"),
    (["bench", "--out", ""], "argument --out: '' is an empty path"),
    (["bench-physics", "", "--out", "x"], "argument exp_dir: '' is an empty path"),
])
def test_every_flag_value_is_refused_by_the_parser(no_compute, capsys, argv, needle):
    """Each command's numeric and named flags are checked by argparse (exit 2, naming the flag) before the
    command reads a file or compiles anything; a flag that sets a config field shares its bounds."""
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert needle in err, err


def test_corrupt_or_foreign_checkpoint(tmp_path, capsys):
    from mjx_biped.storage import store

    out = tmp_path / "exp"
    out.mkdir()
    (out / "checkpoint.npz").write_bytes(b"not a zip file")
    cfg = config.load("configs/def.toml")
    with pytest.raises(store.CheckpointError, match="not a readable mjx_biped checkpoint"):
        checkpoint.load_checkpoint(out / "checkpoint.npz", cfg)
    import numpy as np

    np.savez(out / "checkpoint.npz", format=np.array("someone-else/3"))
    with pytest.raises(store.CheckpointError, match="format 'someone-else/3'"):
        checkpoint.load_checkpoint(out / "checkpoint.npz", cfg)
    assert cli.main(["evolve", "configs/def.toml", "--out", str(tmp_path / "none"), "--resume"]) == 2
    assert "no checkpoint" in capsys.readouterr().err


def test_presets_resolve_every_named_difference():
    p, o = config.resolve(), config.resolve(overrides={"ga.preset": "original"})
    assert (p.ga.elite_fraction, o.ga.elite_fraction) == (0.2, 0.15)
    assert (p.ga.crossover, o.ga.crossover) == ("single_point", "uniform")
    assert (p.ga.init_sigma_mode, o.ga.init_sigma_mode) == ("fixed", "per_run_centre")
    assert (p.body.leg_geometry, o.body.leg_geometry) == ("clean", "code")
    # A single difference can be ablated on top of a preset.
    a = config.resolve(overrides={"ga.preset": "original", "ga.crossover": "single_point"})
    assert a.ga.crossover == "single_point" and a.ga.elite_fraction == 0.15
    assert config.from_dict(o.to_dict()) == o
    # A config saved before a physics choice existed keeps the physics it ran with (config.LEGACY),
    # even where its preset now names another value (the original preset's leg geometry).
    old = o.to_dict()
    del old["body"]["leg_geometry"], old["body"]["welds"], old["controller"]["at_stop"], old["sim"]["dampers"]
    back = config.from_dict(old)
    assert (back.body.leg_geometry, back.body.welds, back.controller.at_stop) == ("clean", "rigid", "servo")


def test_configs_travel_as_package_data():
    """The condition configs live in the package (a non-editable install can run `reproduce`), and the
    package-data pattern in pyproject.toml covers every one of them."""
    import fnmatch
    from pathlib import Path
    import tomllib
    from importlib import resources

    import mjx_biped
    from mjx_biped.studies import protocol

    shipped = sorted(p.name for p in (resources.files("mjx_biped") / "configs").iterdir() if p.name.endswith(".toml"))
    assert {"def.toml", "sq.toml", "bt.toml", "sq-p.toml", "bt-r.toml", "quick.toml"} <= set(shipped)
    assert protocol.CONFIG_DIR == Path(mjx_biped.__file__).resolve().parent / "configs"
    patterns = tomllib.loads(Path("pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["mjx_biped"]
    assert all(any(fnmatch.fnmatch(f"configs/{n}", p) for p in patterns) for n in shipped)


def test_random_bytes_are_refused_without_the_pickle_hint(tmp_path):
    """numpy reads non-zip bytes as a pickle and suggests allow_pickle=True: never passed on."""
    from mjx_biped.storage import store

    p = tmp_path / "checkpoint.npz"
    p.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(store.DamagedCheckpoint) as e:
        checkpoint.load_checkpoint(p)
    assert "pickle" not in str(e.value)
    p.write_bytes(b"\x93NUMPY" + bytes(100))  # a .npy header: numpy's own message, also not passed on
    with pytest.raises(store.DamagedCheckpoint) as e:
        checkpoint.load_checkpoint(p)
    assert "pickle" not in str(e.value)
    import numpy as np

    np.savez(p, format=np.array([None], dtype=object))  # a zip whose member numpy would only unpickle
    with pytest.raises(store.DamagedCheckpoint) as e:
        checkpoint.load_checkpoint(p)
    assert "pickle" not in str(e.value) and "array header is damaged" in str(e.value)


def test_out_naming_a_file_is_refused(no_compute, tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    assert cli.main(["evolve", "configs/def.toml", "--out", str(f)]) == 2
    assert f"--out {f}: is a file" in capsys.readouterr().err
    assert cli.main(["evolve", "configs/def.toml", "--out", str(f / "sub")]) == 2
    assert f"{f} is a file" in capsys.readouterr().err
    assert cli.main(["reproduce", "--scale", "tiny", "--out", str(f)]) == 2
    assert "is a file" in capsys.readouterr().err
    assert cli.main(["resume", str(f)]) == 2
    assert f"is a file (resume takes the --out directory of evolve, sweep or reproduce; a config file starts a run: " \
           f"mjx-biped evolve {f})" in capsys.readouterr().err
    for command in ("render", "export-body", "evaluate"):  # a run directory given as a file, or not there
        assert cli.main([command, str(f)]) == 2
        assert f"{f}: is a file, not a run directory (a finished run's run_NNN" in capsys.readouterr().err
        assert cli.main([command, str(tmp_path / "nothere")]) == 2
        assert f"{tmp_path / 'nothere'}: no such directory (a finished run's" in capsys.readouterr().err
    assert cli.main(["resume", str(tmp_path / "nothere")]) == 2  # not "holds no config.json"
    assert f"resume {tmp_path / 'nothere'}: no such directory" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert cli.main(["resume", str(tmp_path / "empty")]) == 2
    assert "holds no config.json, sweep.json or parts.jsonl (not an experiment, sweep or protocol directory)" \
        in capsys.readouterr().err


def test_init_weight_max_is_bounded_by_the_int32_draw(no_compute, capsys):
    assert cli.main(["evolve", "configs/def.toml", "--set", "ga.init_weight_max=1e30", "--out", "/nonexistent/x"]) == 2
    assert "ga.init_weight_max: 1e+30 is out of range [0.0, 10000000.0]" in capsys.readouterr().err
    # The bound itself draws without overflow.
    import jax

    from mjx_biped.evolution import ga
    from mjx_biped import genotype

    cfg = config.resolve(overrides={"ga.init_weight_max": 1e7, "ga.population": 10})
    s = ga.init(jax.random.PRNGKey(0), cfg.ga, 1, genotype.Layout())
    assert float(abs(s.genomes).max()) <= 1e7


# Were the lock broken, these tests would evolve: a second's worth, not the paper's condition.
_SMALL = ["--runs", "1", "--set", "ga.population=10", "--set", "ga.generations=0", "--set", "sim.lifetime=0.05"]


def test_a_directory_another_process_writes_to_is_refused(tmp_path, capsys):
    """The lock is an flock on DIR/.lock: held here by another open file, as a second process holds it."""
    import fcntl

    from mjx_biped.storage import runs, store

    out = tmp_path / "exp"
    out.mkdir()
    with open(out / runs.LOCK, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        f.write("4242")
        f.flush()
        assert cli.main(["evolve", "configs/def.toml", *_SMALL, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert f"error: {out}: another mjx-biped process is writing to it (pid 4242; it holds {out / runs.LOCK})" in err
        assert not (out / "config.json").exists()
        # An experiment stopped before its first checkpoint: resume and evolve --resume say the lock first
        # (they said what they would do with the directory, then met the lock).
        store.write_json(out / runs.CONFIG, config.resolve(overrides={"ga.population": 10}).to_dict())
        for args in (["resume", str(out)], ["evolve", "configs/def.toml", "--out", str(out), "--resume"]):
            assert cli.main(args) == 2
            got = capsys.readouterr()
            assert got.out == "" and got.err.count("\n") == 1 and "(pid 4242; it holds" in got.err, got
    # The holder writes its own pid; the lock ends with the block.
    import os

    with store.lock(out):
        with pytest.raises(runs.RunsError, match=f"pid {os.getpid()}"):
            with store.lock(out):
                pass
    with store.lock(out):
        pass


def test_ctrl_c_stops_with_the_command_that_continues(tmp_path, capsys, monkeypatch):
    """Stopped with its config.json written: resume DIR. Stopped before it wrote anything: the same command
    (resume DIR answered 'no such directory'), and for a sweep without --resume (which wants a sweep.json)."""
    from mjx_biped.evolution import experiment
    from mjx_biped.storage import store
    from mjx_biped.studies import sweep

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    out = tmp_path / "exp"
    monkeypatch.setattr(experiment, "evolve", interrupted)
    assert cli.main(["evolve", "configs/def.toml", "--out", str(out)]) == cli.EXIT_INTERRUPTED == 130
    err = capsys.readouterr().err
    assert f"mjx-biped: stopped; continue with mjx-biped evolve configs/def.toml --out {out}\n" in err, err
    assert not out.exists() and "Traceback" not in err
    out.mkdir()
    store.write_json(out / "config.json", config.resolve().to_dict())
    monkeypatch.setattr(experiment, "evolve", lambda cfg, out, **k: interrupted())
    assert cli.main(["resume", str(out)]) == cli.EXIT_INTERRUPTED
    assert f"mjx-biped: stopped; continue with mjx-biped resume {out}\n" in capsys.readouterr().err
    monkeypatch.setattr(sweep, "run", interrupted)
    argv = ["sweep", "configs/def.toml", "--grid", "ga.population=10,12", "--out", str(tmp_path / "sw")]
    for extra in ([], ["--resume"]):
        assert cli.main(argv + extra) == cli.EXIT_INTERRUPTED
        assert f"stopped; continue with mjx-biped {' '.join(argv)}\n" in capsys.readouterr().err


def test_the_lock_holds_across_processes(tmp_path, capsys):
    """A real second process holding the directory: refused naming its pid; free again once it ends."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "exp"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from pathlib import Path; from mjx_biped.storage import store\n"
         "with store.lock(Path(sys.argv[1])):\n    print('locked', flush=True); time.sleep(120)", str(out)],
        stdout=subprocess.PIPE, text=True, cwd=root, env={**__import__("os").environ, "PYTHONPATH": str(root)})
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert cli.main(["evolve", "configs/def.toml", *_SMALL, "--out", str(out)]) == 2
        assert f"{out}: another mjx-biped process is writing to it (pid {holder.pid};" in capsys.readouterr().err
        # The lock before what the directory holds (an experiment, while it may be changing), for every command.
        (out / "config.json").write_text(json.dumps(config.resolve().to_dict()))
        for args in (["reproduce", "--scale", "tiny"], ["sweep", "configs/quick.toml", "--grid",
                                                        "ga.mutation_scale=0.05,0.1"], ["resume"]):
            where = [str(out)] if args == ["resume"] else ["--out", str(out)]
            assert cli.main([*args, *where]) == 2
            assert f"{out}: another mjx-biped process is writing to it (pid {holder.pid};" in capsys.readouterr().err
    finally:
        holder.kill()
        holder.wait()
    from mjx_biped.storage import store

    with store.lock(out):  # the kernel released it with the process
        pass


def test_version_names_the_package_and_what_it_runs_on(capsys):
    from importlib import metadata

    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith(f"mjx-biped {metadata.version('mjx_biped')} (")
    assert f"mujoco {metadata.version('mujoco')}" in line and f"jax {metadata.version('jax')}" in line
    assert "\n" not in line


def test_sigterm_stops_as_ctrl_c_does(tmp_path):
    """A real process sent SIGTERM mid-command: one line with the command that continues it, exit code 143."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "exp"
    code = ("import sys, time\nfrom mjx_biped import cli\nfrom mjx_biped.evolution import experiment\n"
            "def slow(*a, **k):\n    print('ready', flush=True)\n    time.sleep(120)\n"
            "experiment.evolve = slow\nsys.exit(cli.main(['evolve', 'configs/quick.toml', '--out', sys.argv[1]]))\n")
    p = subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    try:
        assert p.stdout.readline().strip() == "ready"
        time.sleep(0.2)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == cli.EXIT_TERMINATED == 143, err
    # evolve stood in for, nothing written: the same command continues it (test_ctrl_c_stops_with_the_command_...)
    assert f"mjx-biped: stopped (SIGTERM); continue with mjx-biped evolve configs/quick.toml --out {out}\n" in err
    assert "Traceback" not in err and not out.exists()


def _child(code: str, *args: str):
    """A real process running ``code`` (as from a terminal: pytest-xdist's workers ignore SIGINT, which a child
    inherits), its output piped."""
    import signal
    import subprocess
    import sys

    return subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=Path(__file__).resolve().parents[1],
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _until_ready(p) -> None:
    """Read ``p``'s output up to its line ``ready`` (the command's own lines come before it)."""
    seen = []
    while not seen or seen[-1].strip() != "ready":
        seen.append(p.stdout.readline())
        assert seen[-1], seen  # ended before it


def _stop(p, sig) -> tuple[str, float]:
    """Send ``sig`` to ``p``: (its stderr, seconds until it ended)."""
    import time

    t0 = time.perf_counter()
    p.send_signal(sig)
    _, err = p.communicate(timeout=120)
    return err, time.perf_counter() - t0


def _signalled(code: str, *args: str, after: float, sig) -> tuple[int, str, float]:
    """Run ``code`` in a child (:func:`_child`), send it ``sig`` ``after`` seconds past its ``ready`` line:
    (its exit code, its stderr, seconds from the signal until it ended)."""
    import time

    p = _child(code, *args)
    try:
        _until_ready(p)
        time.sleep(after)
        err, took = _stop(p, sig)
    finally:
        p.kill()
    return p.returncode, err, took


def test_sigterm_stops_a_bench_while_xla_runs_its_program():
    """SIGTERM while a bench's program runs (dispatched by the command itself, not the Evaluator): the process
    ends within seconds, exit code 143. It printed 'stopped' and then ran on for 14 min: an exit waits for the
    program XLA is running."""
    import signal

    code = ("import sys\nimport jax, jax.numpy as jnp\nfrom mjx_biped import cli\nfrom mjx_biped.outputs import benchmark\n"
            "inner = lambda i, v: jax.lax.fori_loop(0, 10**9, lambda j, u: u * 1.0000001 + 1e-9, v)\n"
            "f = jax.jit(lambda x: jax.lax.fori_loop(0, 100, inner, x))\n"
            "def program(*a, **k):\n    print('ready', flush=True)\n    return lambda: f(jnp.float32(0))\n"
            "benchmark.rollout_program = program\n"
            "sys.exit(cli.main(['bench', '--bodies', 'def', '--batches', '8', '--steps', '10', '--no-native']))\n")
    # ready: after bench's compile line; a second later XLA runs the program (minutes)
    rc, err, waited = _signalled(code, after=1.0, sig=signal.SIGTERM)
    assert rc == cli.EXIT_TERMINATED, err
    assert waited < 10.0, waited
    assert "mjx-biped: stopped (SIGTERM)" in err and "Traceback" not in err


def test_a_stop_that_arrives_twice_is_one_stop(tmp_path):
    """``timeout`` and a terminal signal the process and its group, so a Ctrl-C often comes twice: the second,
    during the first one's handling (here while its resume line is worked out, made slow), changes nothing: one
    resume line, exit code 130, no traceback (it was a KeyboardInterrupt traceback, then C++'s terminate)."""
    import signal
    import time

    out = tmp_path / "exp"
    code = ("import sys, time\nfrom mjx_biped import cli, runtime\nfrom mjx_biped.evolution import experiment\n"
            "from mjx_biped.storage import runs\n"
            "def slow(*a, **k):\n    print('ready', flush=True)\n    runtime.interruptible(time.sleep, 120)\n"
            "experiment.evolve = slow\nreal = runs.is_experiment\n"
            "def late(d):\n    time.sleep(1.5)\n    return real(d)\n"
            "runs.is_experiment = late\n"
            "sys.exit(cli.main(['evolve', 'configs/quick.toml', '--out', sys.argv[1]]))\n")
    p = _child(code, str(out))
    try:
        _until_ready(p)
        time.sleep(0.2)
        p.send_signal(signal.SIGINT)
        time.sleep(0.5)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == cli.EXIT_INTERRUPTED, err
    assert err.count("mjx-biped: stopped") == 1 and "Traceback" not in err and "terminate" not in err, err
    assert f"mjx-biped: stopped; continue with mjx-biped evolve configs/quick.toml --out {out}" in err


def test_a_stop_raised_where_python_drops_it_still_stops(tmp_path):
    """A signal's exception raised inside a garbage-collection callback (jax frees device buffers in one) is
    printed and dropped by Python: a sweep stopped with SIGTERM so went on computing for hours. The stop is
    remembered and raised again by the next wait for a compile or an episode (runtime.interruptible)."""
    import signal

    out = tmp_path / "exp"
    code = ("import gc, sys, time\nfrom mjx_biped import cli, runtime\nfrom mjx_biped.evolution import experiment\n"
            "def slow(*a, **k):\n"
            "    def cb(phase, info):\n        if phase == 'start':\n            time.sleep(0.3)\n"
            "    gc.callbacks.append(cb)\n    print('ready', flush=True)\n    t0 = time.time()\n"
            "    while time.time() - t0 < 2:\n        gc.collect()\n"  # the main thread mostly inside cb
            "    gc.callbacks.remove(cb)\n    runtime.interruptible(time.sleep, 120)\n"
            "experiment.evolve = slow\n"
            "sys.exit(cli.main(['evolve', 'configs/quick.toml', '--out', sys.argv[1]]))\n")
    rc, err, took = _signalled(code, str(out), after=0.5, sig=signal.SIGTERM)
    assert "Exception ignored" in err and "Terminated" in err, err  # the drop this test is about happened
    assert rc == cli.EXIT_TERMINATED and took < 20, err
    assert "mjx-biped: stopped (SIGTERM); continue with" in err


def test_each_command_refuses_a_directory_of_another_kind_naming_both_kinds(tmp_path, capsys):
    """evolve, sweep and reproduce each write their own files at the top of --out: into another command's
    directory (evolve into a sweep had written an experiment over it) they are refused, with or without
    --resume, pointing at the command that continues what is there."""
    exp, swp, pro = tmp_path / "exp", tmp_path / "swp", tmp_path / "pro"
    exp.mkdir()
    (exp / "config.json").write_text(json.dumps(config.resolve().to_dict()))
    swp.mkdir()
    (swp / "sweep.json").write_text("{}")
    pro.mkdir()
    (pro / "parts.jsonl").write_text("")
    quick, grid = "configs/quick.toml", ["--grid", "ga.mutation_scale=0.05,0.1"]
    cases = [(["reproduce", "--scale", "tiny"], exp, "an experiment directory (config.json), not a protocol"),
             (["reproduce", "--scale", "tiny"], swp, "a sweep directory (sweep.json), not a protocol"),
             (["evolve", quick], swp, "a sweep directory (sweep.json), not an experiment"),
             (["evolve", quick], pro, "a protocol directory (parts.jsonl), not an experiment"),
             (["sweep", quick, *grid], exp, "an experiment directory (config.json), not a sweep"),
             (["sweep", quick, *grid], pro, "a protocol directory (parts.jsonl), not a sweep")]
    for command, out, needle in cases:
        for resume in ([], ["--resume"]):
            assert cli.main([*command, "--out", str(out), *resume]) == 2, (command, out)
            err = capsys.readouterr().err
            assert f"--out {out}: {needle}; continue it with mjx-biped resume {out}, or give {command[0]} a new " \
                   "--out" in err, err
    # Without --resume, a directory of its own kind is continued with resume; other files are left alone.
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    for command, own, kind in ((["sweep", quick, *grid], swp, "sweep"), (["reproduce", "--scale", "tiny"], pro,
                                                                      "protocol")):
        assert cli.main([*command, "--out", str(own)]) == 2
        assert f"--out {own}: holds a {kind} already; continue it with mjx-biped resume {own} (or this command " \
               "with --resume)" in capsys.readouterr().err
        assert cli.main([*command, "--out", str(other)]) == 2
        assert f"--out {other}: not empty, and not a {kind} directory; give {command[0]} a new or empty --out" \
            in capsys.readouterr().err
    (exp / "checkpoint.npz").write_bytes(b"x")  # an evolved experiment: evolve without --resume
    assert cli.main(["evolve", quick, "--out", str(exp)]) == 2
    assert f"already holds an experiment; continue it with mjx-biped resume {exp}" in capsys.readouterr().err
    (exp / "checkpoint.npz").unlink()
    assert sorted(p.name for p in exp.iterdir()) == ["config.json"]  # nothing started inside any of them
    assert sorted(p.name for p in swp.iterdir()) == ["sweep.json"]
    assert sorted(p.name for p in pro.iterdir()) == ["parts.jsonl"]
    assert sorted(p.name for p in other.iterdir()) == ["notes.txt"]


def test_a_non_finite_number_is_named_as_such():
    for v in (float("nan"), float("inf"), float("-inf")):
        with pytest.raises(config.ConfigError, match=f"sim.lifetime: {v} is not a finite number"):
            config.resolve(overrides={"sim.lifetime": v})


@pytest.mark.fast
@pytest.mark.parametrize("key, hint", [("ga.populaton", "ga.population"), ("sim.lifetme", "sim.lifetime"),
                                       ("population", "ga.population"), ("ga.zzz", None)])
def test_a_misspelt_key_gets_the_nearest_field(key, hint):
    with pytest.raises(config.ConfigError) as e:
        config.resolve(overrides={key: 1})
    assert str(e.value).startswith(f"{key}: unknown config key")
    assert (f"(did you mean {hint}?)" in str(e.value)) if hint else "did you mean" not in str(e.value)


@pytest.mark.slow
def test_ctrl_c_in_a_compile_of_minutes_stops_within_seconds(tmp_path):
    """Ctrl-C while XLA compiles a program that takes minutes on this CPU (body.welds = ode_3d, a fresh cache): the
    process ends within seconds with the line that continues it, exit code 130, instead of after the compile."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "exp"
    env = {**os.environ, "MJX_BIPED_CACHE": str(tmp_path / "cache"), "PYTHONUNBUFFERED": "1"}
    # The child says when XLA starts building a program, and in which thread (the rollout's: in the compute thread,
    # past tracing and lowering, which Python interrupts anyway; the main thread's small programs come before it).
    code = ("import sys, threading\nfrom jax import monitoring\nfrom mjx_biped import cli\n"
            "monitoring.register_event_listener(lambda e, **k: e == '/jax/compilation_cache/compile_requests_use_cache'"
            " and print('xla compile in', threading.current_thread().name, flush=True))\nsys.exit(cli.main(sys.argv[1:]))\n")
    p = subprocess.Popen([sys.executable, "-c", code, "evolve", "configs/quick.toml", "--out", str(out), *_SMALL,
                          "--set", "body.welds=ode_3d"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=env, cwd=Path(__file__).resolve().parents[1],
                         # as from a terminal: pytest-xdist's workers ignore SIGINT, which a child inherits
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        seen = []
        while not (seen and seen[-1].startswith("xla compile in mjx_biped-compute")
                   and any(s.startswith("compiling the rollout") for s in seen)):
            line = p.stdout.readline()
            assert line, (seen, p.stderr.read())
            seen.append(line)
        time.sleep(2.0)
        assert p.poll() is None  # still compiling (minutes)
        err, waited = _stop(p, signal.SIGINT)
    finally:
        p.kill()
    assert p.returncode == cli.EXIT_INTERRUPTED == 130, err
    assert waited < 10.0, waited
    # the compile line said the wait to expect
    assert any("building it takes 7 min or more on a 2-core CPU with body.welds = 'ode_3d'" in s for s in seen), seen
    assert f"mjx-biped: stopped; continue with mjx-biped resume {out}" in err and "Traceback" not in err


@pytest.mark.fast
def test_the_compile_line_says_what_the_physics_costs_to_build():
    from mjx_biped.physics import rollout

    assert rollout.compile_cost(config.resolve()) == "building it takes about 1 min on a 2-core CPU"
    slow = rollout.compile_cost(config.resolve(overrides={"body.joint_compliance": "ode_rows"}))
    assert slow == "building it takes 2-3 min on a 2-core CPU with body.joint_compliance = 'ode_rows'"
    assert "GPU" in rollout.compile_cost(config.resolve(), "gpu")
    assert "about 1 min on a 2-core CPU" in rollout.compile_cost(config.resolve())  # on this CPU


@pytest.mark.fast
@pytest.mark.parametrize("text", ["", "# only a comment\n"])
def test_a_config_that_sets_nothing_is_refused_not_run_at_paper_size(tmp_path, capsys, text):
    cfg = tmp_path / "empty.toml"
    cfg.write_text(text)
    out = tmp_path / "exp"
    assert cli.main(["evolve", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"config: '{cfg}' sets nothing" in err and "configs/quick.toml" in err
    assert not out.exists()


@pytest.mark.fast
def test_a_run_says_at_most_how_long_it_takes_here():
    """The run's header bounds its cost from the measured step costs (backend.STEP_COST): the paper's def on one
    H100's MJX-Warp about 1.2 h of steps, on this 2-core CPU days; nothing where nothing was measured."""
    from mjx_biped.physics import backend

    steps = 501 * 12000  # 500 generations after generation 0, 60 s of 5 ms steps
    assert backend.expected_seconds("warp", 3000, steps, "gpu") == pytest.approx(steps * 0.7415e-3, rel=1e-3)
    assert runtime.duration(backend.expected_seconds("jax", 3000, steps, "cpu")) == "14.4 days"
    assert backend.expected_seconds("warp", 3000, steps, "cpu") is None
    assert [runtime.duration(s) for s in (45, 720, 3.4 * 3600)] == ["45 s", "12 min", "3.4 h"]
    assert [runtime.about(s) for s in (0.2, 45)] == ["under 1 s", "about 45 s"]  # not "about under 1 s"
