"""scripts/gpu_run.sh, dry run on the CPU: unpacking of the carried parts and the jobs' commands."""

from __future__ import annotations

import io
import json
import lzma
import os
import re
import shlex
import subprocess
import sys
import tarfile
from pathlib import Path

import numpy as np
import pytest

from mjx_biped import cli, config

pytestmark = pytest.mark.fast  # make test-fast: this module's tests are all quick

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "gpu_run.sh"


def _carry(tmp: Path) -> bytes:
    """A fake carry: a base archive holding a package and warp's folder, and warp.so in three xz parts."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for name, data in (("fakepkg_gpu/__init__.py", b"X = 42\n"), ("warp/__init__.py", b"")):
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
        d = tarfile.TarInfo("warp/bin")
        d.type = tarfile.DIRTYPE
        tar.addfile(d)
    for g in ("g1", "g2", "g3"):
        (tmp / "carry" / g).mkdir(parents=True)
        (tmp / "carry" / g / "warpso.parts").write_text("3\n")
    (tmp / "carry/g1/base.tar.xz").write_bytes(lzma.compress(buf.getvalue()))
    so = np.random.default_rng(0).bytes(50_000)
    xz = lzma.compress(so)
    (tmp / "carry/g1/warpso.xz.1").write_bytes(xz[:1000])
    (tmp / "carry/g2/warpso.xz.2").write_bytes(xz[1000:2000])
    (tmp / "carry/g3/warpso.xz.3").write_bytes(xz[2000:])
    return so


def _run(tmp: Path, job: str, *args: str, parts=("g1", "g2", "g3"), env: dict | None = None
         ) -> subprocess.CompletedProcess:
    carry = tmp / f"carry-{'-'.join(parts)}"
    carry.mkdir(exist_ok=True)
    for p in parts:
        if not (carry / p).exists():
            os.symlink(tmp / "carry" / p, carry / p)
    # the suite's own compile caches (MJX_BIPED_CACHE, WARP_CACHE_PATH) are not the fake machine's: gpu_run.sh's default
    env = {**{k: v for k, v in os.environ.items() if k not in ("MJX_BIPED_CACHE", "WARP_CACHE_PATH")}, "GPU_RUN_DRY": "1",
           "GPU_RUN_CARRY": str(carry), "GPU_RUN_STASH": str(tmp / "stash"), "OUT": str(tmp / "out"), **(env or {})}
    return subprocess.run(["bash", str(SCRIPT), job, *args], capture_output=True, text=True, env=env, timeout=120)


def _commands(stdout: str) -> list[list[str]]:
    return [shlex.split(line)[1:] for line in stdout.splitlines() if line.startswith("mjx-biped ")]


def test_the_last_call_without_an_earlier_part_says_which(tmp_path):
    _carry(tmp_path)
    r = _run(tmp_path, "bench-warp", parts=("g3",))
    assert r.returncode == 3 and "part 1 is not on this machine" in r.stderr
    assert _run(tmp_path, "unpack", parts=("g1",)).returncode == 0
    r = _run(tmp_path, "bench-warp", parts=("g3",))  # part 2's call was skipped
    assert r.returncode == 3 and "part 2 is not on this machine" in r.stderr
    assert not (tmp_path / "stash/site/warp/bin/warp.so").exists()


def test_a_resplit_keeps_every_carry_under_its_size_and_the_calls_reassemble_it(tmp_path):
    """RESPLIT=1 scripts/pack_gpu.sh: warp.so's parts again at PART_BYTES per carry (the base beside part 1), the
    compile caches moved out of the old .carry/g4, stale carries gone; gpu_run.sh's calls, one per carry in order,
    reassemble the same warp.so."""
    so = _carry(tmp_path)
    carry = tmp_path / "carry"
    (carry / "g4").mkdir()
    (carry / "g4/cache.tgz").write_bytes(b"caches")  # where take_in_part kept them before
    base = (carry / "g1/base.tar.xz").stat().st_size
    part = base + 600
    env = {**os.environ, "RESPLIT": "1", "PART_BYTES": str(part), "GPU_RUN_CARRY": str(carry)}
    r = subprocess.run(["bash", str(ROOT / "scripts/pack_gpu.sh")], capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    n = int((carry / "g1/warpso.parts").read_text())
    assert n == 1 + -(-(len(lzma.compress(so)) - 600) // part) and n > 3  # smaller carries: more of them
    assert sorted(p.name for p in carry.iterdir()) == sorted([f"g{k}" for k in range(1, n + 1)] + ["cache"])
    assert (carry / "cache/cache.tgz").read_bytes() == b"caches"
    for k in range(1, n + 1):
        g = carry / f"g{k}"
        assert sum(f.stat().st_size for f in g.iterdir() if f.name != "warpso.parts") <= part, k
    for k in range(1, n + 1):
        r = _run(tmp_path, "unpack", parts=(f"g{k}",))
        assert r.returncode == 0, r.stderr
    assert (tmp_path / "stash/site/warp/bin/warp.so").read_bytes() == so
    env["PART_BYTES"] = str(base)  # no room for part 1 beside the base: said, nothing changed
    r = subprocess.run(["bash", str(ROOT / "scripts/pack_gpu.sh")], capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 1 and "leaves no room beside the base" in r.stderr
    assert int((carry / "g1/warpso.parts").read_text()) == n


def test_a_resplit_without_part_bytes_sizes_the_carries_to_fit_beside_the_tree(tmp_path):
    """Without PART_BYTES the carries are what the device tool's 64 MiB leaves beside this tree (session 27's first call
    was refused: 42.6 MB of tree beside a 23 MB carry), with 6 MB to spare, and never above 23 MB."""
    _carry(tmp_path)
    carry = tmp_path / "carry"
    env = {k: v for k, v in os.environ.items() if k != "PART_BYTES"} | {"RESPLIT": "1", "GPU_RUN_CARRY": str(carry)}
    r = subprocess.run(["bash", str(ROOT / "scripts/pack_gpu.sh")], capture_output=True, text=True, env=env, timeout=60,
                       cwd=ROOT)
    assert r.returncode == 0, r.stderr
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                            capture_output=True, check=True).stdout.split(b"\0")
    tree = sum(os.lstat(ROOT / n.decode()).st_size for n in listed if n and os.path.lexists(ROOT / n.decode()))
    part = int(re.search(r"carries of at most (\d+) bytes", r.stdout).group(1))
    assert part == min(23_000_000, 64 * 2**20 - tree - 6_000_000)
    assert tree + part <= 64 * 2**20 - 6_000_000
    for g in carry.iterdir():
        assert sum(f.stat().st_size for f in g.iterdir() if f.name != "warpso.parts") <= part, g


def test_three_calls_unpack_and_reassemble_then_the_jobs_are_valid_commands(tmp_path):
    so = _carry(tmp_path)
    r1 = _run(tmp_path, "bench-jax", parts=("g1",))
    assert r1.returncode == 0, r1.stderr
    site = tmp_path / "stash/site"
    assert (site / "fakepkg_gpu/__init__.py").read_text() == "X = 42\n"
    assert not (site / "warp/bin/warp.so").exists()
    assert _run(tmp_path, "unpack", parts=("g2",)).returncode == 0
    assert not (site / "warp/bin/warp.so").exists()  # not before the last part
    r2 = _run(tmp_path, "bench-warp", parts=("g3",))
    assert r2.returncode == 0, r2.stderr
    assert (site / "warp/bin/warp.so").read_bytes() == so
    jax_cmds, warp_cmds = _commands(r1.stdout), _commands(r2.stdout)
    assert (tmp_path / "out/bench-jax.log").read_text() == r1.stdout
    flat = [" ".join(c) for c in jax_cmds]
    assert any("--batches 3000 21000" in c and "sim.step=separate" in c for c in flat)
    assert any("configs/def.toml" in c and "ga.reevaluate_elites=true" in c for c in flat)
    assert any("sim.impl=warp" in " ".join(c) for c in warp_cmds)
    parser = cli._parser()
    fid = _commands(_run(tmp_path, "fidelity-evolve", "--set", "sim.friction_model=coulomb").stdout)
    assert [c[1] for c in fid] == ["configs/def.toml", "configs/sq.toml", "configs/bt.toml"]
    assert all("ga.preset=original" in c and "sim.friction_model=coulomb" in c for c in fid)
    for c in jax_cmds + warp_cmds + fid + _commands(_run(tmp_path, "gen-warp").stdout):
        args = parser.parse_args(c)  # every command is one the CLI takes, with valid settings
        assert args.command in ("bench", "evolve", "bench-physics")
        if args.command == "evolve":
            config.load(ROOT / args.config, dict(config.parse_override(s) for s in args.overrides))
        if args.command == "bench":
            over = dict(config.parse_override(s) for s in args.overrides)
            for body in args.bodies:
                config.resolve(overrides={"body.morphology": body, **over})


def test_reproduce_part_archive_holds_results_paper(tmp_path):
    """Wherever the part ran (the GPU machine's own copy), paper.tgz unpacks as results/paper in the project."""
    work = tmp_path / "stash" / "paper"
    (work / "def").mkdir(parents=True)
    (work / "def" / "curve.csv").write_text("generation,best\n")
    (tmp_path / "out").mkdir()
    env = {**os.environ, "PAPER_DIR": str(work), "MJX_BIPED": "true", "OUT": str(tmp_path / "out")}
    r = subprocess.run(["bash", str(ROOT / "scripts" / "reproduce_part.sh"), "1"], capture_output=True, text=True,
                       env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    with tarfile.open(tmp_path / "out" / "paper.tgz") as tar:
        names = tar.getnames()
    assert "results/paper/def/curve.csv" in names and all(n.startswith("results/paper") for n in names), names


def test_lanes_are_reproduce_commands_side_by_side_sharing_the_gpu(tmp_path):
    _carry(tmp_path)
    r = _run(tmp_path, "lanes", "7.5", "def", "sq,sq-r,sq-p", "bt,bt-r,bt-p", "--", "--set", "sim.impl=warp")
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if "mjx-biped reproduce" in ln]
    assert len(lines) == 3 and all(ln.startswith("XLA_PYTHON_CLIENT_MEM_FRACTION=0.250 ") for ln in lines)
    parser = cli._parser()
    lanes = []
    for ln in lines:
        args = parser.parse_args(shlex.split(ln)[2:])  # a command the CLI takes, flags valid
        assert args.command == "reproduce" and args.resume and args.max_minutes == 7.5
        assert args.overrides == ["sim.impl=warp"]
        lanes.append(args.only)
    assert lanes == [("def",), ("sq", "sq-r", "sq-p"), ("bt", "bt-r", "bt-p")]
    assert _run(tmp_path, "lanes", "7.5").returncode == 2
    # LANE_XLA_FLAGS: XLA options added to the lane processes' own (graph-ab's command buffers over loops)
    flags = "--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"
    r = _run(tmp_path, "lanes", "7.5", "sq-p", "bt-p", "--", "--set", "sim.warp_graph=xla",
             env={"LANE_XLA_FLAGS": flags, "XLA_FLAGS": "--xla_a=1"})
    lines = [shlex.split(ln) for ln in r.stdout.splitlines() if "mjx-biped reproduce" in ln]
    assert [ln[0] for ln in lines] == [f"XLA_FLAGS=--xla_a=1 {flags}"] * 2


def _fake_mps(tmp: Path, start_rc: int) -> tuple[dict, Path]:
    """A stand-in for nvidia-cuda-mps-control on PATH: logs each call (argv and stdin); no daemon runs, and
    ``-d`` exits with ``start_rc``."""
    bin_dir, log = tmp / "fakebin", tmp / "mps-calls.log"
    bin_dir.mkdir(exist_ok=True)
    exe = bin_dir / "nvidia-cuda-mps-control"
    exe.write_text(f"""#!/usr/bin/env bash
if [ "$#" -gt 0 ]; then echo "argv $*" >> {log}; exit {start_rc}; fi
cmd=$(cat); echo "stdin $cmd pipe=$CUDA_MPS_PIPE_DIRECTORY" >> {log}
[ "$cmd" = quit ]  # get_server_list fails: no daemon is running yet
""")
    exe.chmod(0o755)
    return {"PATH": f"{bin_dir}:{os.environ['PATH']}"}, log


def test_lanes_start_cuda_mps_before_and_stop_it_after(tmp_path):
    _carry(tmp_path)
    env, log = _fake_mps(tmp_path, start_rc=0)
    r = _run(tmp_path, "lanes", "7", "def", "sq,sq-r,sq-p", env=env)
    assert r.returncode == 0, r.stderr
    calls = log.read_text().splitlines()
    assert calls[0].startswith("stdin get_server_list") and calls[1] == "argv -d", calls
    assert calls[2].startswith("stdin quit pipe=") and str(tmp_path / "stash") in calls[2], calls
    out = r.stdout.splitlines()
    on = next(i for i, ln in enumerate(out) if "CUDA MPS on" in ln)
    first_lane = next(i for i, ln in enumerate(out) if "mjx-biped reproduce" in ln)
    assert on < first_lane and "CUDA MPS stopped" in out[-1]


def test_lanes_run_time_sliced_when_mps_cannot_start_or_is_off(tmp_path):
    _carry(tmp_path)
    env, log = _fake_mps(tmp_path, start_rc=1)
    r = _run(tmp_path, "lanes", "7", "def", env=env)
    assert r.returncode == 0 and "CUDA MPS could not start: lanes time-sliced" in r.stdout, r.stdout
    assert not any("quit" in ln for ln in log.read_text().splitlines())  # nothing to stop
    r = _run(tmp_path, "lanes", "7", "def", env={**env, "MPS": "0"})
    assert r.returncode == 0 and "MPS=0: lanes time-sliced" in r.stdout
    assert len([ln for ln in r.stdout.splitlines() if "mjx-biped reproduce" in ln]) == 1


def test_anatomy_job_is_valid_commands_of_the_bench_and_bench_anatomy(tmp_path):
    """gpu_run.sh anatomy: the episode under Warp's graph modes and with tight buffers, the bare step and pure
    Warp, a profile and the census: every line a command the CLI takes, with valid settings."""
    _carry(tmp_path)
    r = _run(tmp_path, "anatomy")
    assert r.returncode == 0, r.stderr
    cmds = _commands(r.stdout)
    parser = cli._parser()
    parsed = [parser.parse_args(c) for c in cmds]
    assert [a.command for a in parsed] == ["bench", "bench", "bench", "bench-anatomy", "bench-anatomy", "bench-anatomy"]
    graphs, tight, unroll, bare, prof, census = parsed
    assert graphs.warp_graph == ["WARP", "WARP_STAGED_EX", "JAX"] and graphs.batches == [3000, 9000]
    assert tight.warp_capacity is not None and tight.warp_graph is None and tight.no_native
    assert unroll.unroll == [1, 4] and unroll.batches == [3000, 9000] and unroll.warp_graph is None
    assert bare.parts == ["bare", "position", "warp"] and bare.batches == [3000, 9000]
    assert bare.steps == graphs.steps == 500
    assert prof.parts == ["testspeed", "profile"] and prof.batches == [3000] and prof.steps == 200
    assert prof.trace_dir.endswith("anatomy-trace")
    assert census.parts == ["census"] and census.bodies == ["def", "sq"] and census.batches == [3000]
    for a in parsed:
        over = dict(config.parse_override(s) for s in a.overrides)
        assert over == {"sim.impl": "warp"}
        for body in a.bodies:
            config.resolve(overrides={"body.morphology": body, **over})
    assert (tmp_path / "out/anatomy.log").read_text() == r.stdout
    r = _run(tmp_path, "anatomy", env={"TIGHT": "12/20"})
    assert parser.parse_args(_commands(r.stdout)[1]).warp_capacity == (12, 20)


def _ab_job(tmp_path, job):
    """An A/B job's dry run on a stored experiment: its bench runs as (bodies, batches, warp_step, solver_loop) of
    the configs they resolve to, and its bench-physics call (the third command, after sq's pair)."""
    _carry(tmp_path)
    r = _run(tmp_path, job, "results/fidelity/project-long-bt")
    assert r.returncode == 0, r.stderr
    parser = cli._parser()
    parsed = [parser.parse_args(c) for c in _commands(r.stdout)]
    assert [a.command for a in parsed] == ["bench", "bench", "bench-physics", "bench", "bench"]
    runs = []
    for a in parsed[:2] + parsed[3:]:
        over = dict(config.parse_override(s) for s in a.overrides)
        sim = config.resolve(overrides={"body.morphology": a.bodies[0], **over}).sim
        runs.append((a.bodies, a.batches, sim.warp_step, sim.warp_solver_loop))
    return runs, parsed[2]


def test_split_ab_times_both_steps_and_judges_split_against_the_floor(tmp_path):
    """gpu_run.sh split-ab EXP: sq then def, each with sim.warp_step separate then split (valid configs), and
    bench-physics of warp_split:4/8 against warp:4/8 with a repeat as the floor, after sq's pair."""
    runs, phys = _ab_job(tmp_path, "split-ab")
    assert runs == [(["sq"], [3000, 9000], "separate", "conditional"), (["sq"], [3000, 9000], "split", "conditional"),
                    (["def"], [3000, 9000], "separate", "conditional"), (["def"], [3000, 9000], "split", "conditional")]
    assert phys.settings == ["warp_split:4/8", "warp:4/8"] and phys.reference == "warp:4/8"
    assert config.parse_setting("warp_split:4/8")["sim.warp_step"] == "split"


def test_loop_ab_times_both_solver_loops_on_the_split_step(tmp_path):
    """gpu_run.sh loop-ab EXP: sq then def, each on the split step with sim.warp_solver_loop conditional then fixed
    (valid configs), and bench-physics of warp_split_fixed:4/8 against warp_split:4/8 with a repeat as the floor."""
    runs, phys = _ab_job(tmp_path, "loop-ab")
    assert runs == [(["sq"], [3000, 9000], "split", "conditional"), (["sq"], [3000, 9000], "split", "fixed"),
                    (["def"], [3000, 9000], "split", "conditional"), (["def"], [3000, 9000], "split", "fixed")]
    assert phys.settings == ["warp_split_fixed:4/8", "warp_split:4/8"] and phys.reference == "warp_split:4/8"


def test_chunk_ab_times_chunk_against_split_and_judges_it_against_the_floor(tmp_path):
    """gpu_run.sh chunk-ab EXP: sq then def, each with sim.warp_step split then chunk (valid configs), and
    bench-physics of warp_chunk:4/8 against warp_split32:4/8 (split at float32, the kernels' precision) with a repeat
    as the floor."""
    runs, phys = _ab_job(tmp_path, "chunk-ab")
    r = _run(tmp_path, "chunk-ab", "results/fidelity/project-long-bt")
    assert {a.steps for a in map(cli._parser().parse_args, _commands(r.stdout)) if a.command == "bench"} == {2000}
    assert runs == [(["sq"], [3000, 9000], "split", "conditional"), (["sq"], [3000, 9000], "chunk", "conditional"),
                    (["def"], [3000, 9000], "split", "conditional"), (["def"], [3000, 9000], "chunk", "conditional")]
    assert phys.settings == ["warp_chunk:4/8", "warp_split32:4/8"] and phys.reference == "warp_split32:4/8"
    assert config.parse_setting("warp_chunk:4/8")["sim.warp_step"] == "chunk"
    split32 = config.parse_setting("warp_split32:4/8")
    assert split32["sim.warp_step"] == "split" and split32["sim.matmul"] == "float32"
    assert "sim.matmul" not in config.parse_setting("warp_split:4/8")  # the others keep the experiment's


def test_stage2_ab_times_each_layouts_processes_together(tmp_path):
    """gpu_run.sh stage2-ab: the stage as it runs (sq and bt, 3,000 worlds each), then the same worlds over four
    processes; each layout's processes share one barrier and count, split the memory, and are valid configs."""
    import sys

    _carry(tmp_path)
    r = _run(tmp_path, "stage2-ab")
    assert r.returncode == 0, r.stderr
    lines = [shlex.split(line) for line in r.stdout.splitlines() if "concurrent_bench.py" in line]
    layouts: dict[str, list] = {}
    for words in lines:
        env, args = words[0], words[2:]
        get = {k: args[args.index(k) + 1] for k in ("--layout", "--body", "--worlds", "--barrier", "--n", "--id")}
        layouts.setdefault(get["--layout"], []).append((env, get))
    assert list(layouts) == ["sq:3000,bt:3000", "sq:1500,sq:1500,bt:1500,bt:1500"]
    for name, procs in layouts.items():
        assert [int(g["--id"]) for _, g in procs] == list(range(len(procs)))
        assert {g["--n"] for _, g in procs} == {str(len(procs))} and len({g["--barrier"] for _, g in procs}) == 1
        assert {env for env, _ in procs} == {f"XLA_PYTHON_CLIENT_MEM_FRACTION={round(0.8 / len(procs), 3)}"}
        assert sorted(f"{g['--body']}:{g['--worlds']}" for _, g in procs) == sorted(name.split(","))
        for _, g in procs:
            config.resolve(overrides={"body.morphology": g["--body"], "sim.impl": "warp"})
    assert len({procs[0][1]["--barrier"] for procs in layouts.values()}) == 2  # a barrier per layout
    # the summary of a file with one layout's records
    f = tmp_path / "rec.jsonl"
    f.write_text("".join(json.dumps({"layout": "a", "body": "sq", "batch": 10, "latency_ms": 1.0, "world_steps_per_s": w,
                                     "window": win}) + "\n" for w, win in ((2e6, [0.0, 10.0]), (3e6, [5.0, 10.0]))))
    s = subprocess.run([sys.executable, str(ROOT / "scripts/evidence/concurrent_bench.py"), "--summarize", str(f)],
                       capture_output=True, text=True, timeout=120)
    assert s.returncode == 0, s.stderr
    assert s.stdout.strip() == ("stage2-ab: a: 2 processes, 5.00 M world-steps/s (sq 10 1.000 ms, sq 10 1.000 ms); "
                                "windows shared 50%")


def test_gaps_job_profiles_the_warp_steps_and_solver_loops(tmp_path):
    """gpu_run.sh gaps: bench-anatomy's profile of sq at 3,000 worlds on the split step with the conditional then
    the fixed solver loop, then on the separate step, each its own trace directory; valid command lines whose
    configs resolve."""
    _carry(tmp_path)
    r = _run(tmp_path, "gaps")
    assert r.returncode == 0, r.stderr
    parser = cli._parser()
    parsed = [parser.parse_args(c) for c in _commands(r.stdout)]
    assert [(a.command, a.parts, a.bodies, a.batches, a.steps) for a in parsed] == \
        [("bench-anatomy", ["profile"], ["sq"], [3000], 200)] * 3
    steps = []
    for a in parsed:
        over = dict(config.parse_override(s) for s in a.overrides)
        sim = config.resolve(overrides={"body.morphology": "sq", **over}).sim
        steps.append((sim.warp_step, sim.warp_solver_loop))
        assert over["sim.impl"] == "warp"
    assert steps == [("split", "conditional"), ("split", "fixed"), ("separate", "conditional")]
    assert [Path(a.trace_dir).name for a in parsed] == ["split-conditional", "split-fixed", "separate-conditional"]
    r = _run(tmp_path, "gaps", env={"GAPS_VARIANTS": "chunk:conditional split:conditional"})
    parsed = [parser.parse_args(c) for c in _commands(r.stdout)]
    assert [Path(a.trace_dir).name for a in parsed] == ["chunk-conditional", "split-conditional"]
    assert config.resolve(overrides=dict(config.parse_override(s) for s in parsed[0].overrides)).sim.warp_step == "chunk"


def test_graph_ab_job_times_xla_capturing_the_warp_calls_with_and_without_its_loop_buffers(tmp_path):
    """gpu_run.sh graph-ab EXP: sq then def, each the default, then sim.warp_graph = xla with the fixed solver loop
    (the conditional node cannot be a child graph), then that with XLA's command buffers over while loops and
    conditionals (XLA_FLAGS on that command alone); sq's profile and bench-physics of warp_xla:4/8 under the last;
    configs that resolve."""
    _carry(tmp_path)
    r = _run(tmp_path, "graph-ab", "results/fidelity/project-long-bt")
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if "mjx-biped " in ln]
    loops = "XLA_FLAGS=--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL --xla_gpu_graph_min_graph_size=1 "
    assert [ln.startswith(loops) for ln in lines] == [False, False, True] * 2 + [True, True]
    parser = cli._parser()
    parsed = [parser.parse_args(shlex.split(ln.split("mjx-biped ", 1)[1])) for ln in lines]
    *timed, phys = parsed
    assert [(a.command, a.bodies) for a in timed] == [("bench", [b]) for b in ("sq", "def") for _ in range(3)] + \
        [("bench-anatomy", ["sq"])]
    graphs = []
    for a in timed:
        over = dict(config.parse_override(s) for s in a.overrides)
        sim = config.resolve(overrides={"body.morphology": a.bodies[0], **over}).sim
        assert (sim.impl, sim.warp_step) == ("warp", "split") and a.warp_graph is None
        graphs.append((sim.warp_graph, sim.warp_solver_loop))
    assert graphs == [("warp", "conditional"), ("xla", "fixed"), ("xla", "fixed")] * 2 + [("xla", "fixed")]
    assert [a.batches for a in timed] == [[3000, 9000]] * 6 + [[3000]] and timed[-1].parts == ["profile"]
    assert (phys.command, phys.exp_dir, phys.settings, phys.reference) == (
        "bench-physics", "results/fidelity/project-long-bt", ["warp_xla:4/8", "warp_split:4/8"], "warp_split:4/8")


def test_warp_ab_job_times_both_warp_steps_and_checks_per_world_bodies(tmp_path):
    """gpu_run.sh warp-ab [EXP]: the bench with sim.warp_step separate and merged (valid command lines, each a
    config that resolves), bench-physics of merged against the default with a repeat as floor, the bodies check."""
    _carry(tmp_path)
    r = _run(tmp_path, "warp-ab", "results/fidelity/project-long-bt")
    assert r.returncode == 0, r.stderr
    cmds = _commands(r.stdout)
    parser = cli._parser()
    steps = []
    for cmd in cmds[:2] + cmds[3:5]:  # sq's A/B first (the protocol's critical path), def's after bench-physics
        args = parser.parse_args(cmd)
        over = dict(config.parse_override(o) for o in args.overrides)
        steps.append((args.bodies, config.resolve(overrides=over).sim.warp_step))
    assert steps == [(["sq"], "separate"), (["sq"], "merged"), (["def"], "separate"), (["def"], "merged")]
    phys = parser.parse_args(cmds[2])
    assert phys.command == "bench-physics" and phys.settings == ["warp_merged:4/8", "warp:4/8"] and phys.reference == "warp:4/8"
    rows = parser.parse_args(cmds[5])
    assert dict(config.parse_override(o) for o in rows.overrides)["body.joint_compliance"] == "ode_rows"
    checks = [line for line in r.stdout.splitlines() if "scripts/evidence/warp_batch_check.py" in line]
    # the protocol's leg fields and the body map's fields before bench-physics; every case and mode in the end
    assert r.stdout.index("--cases fields-def fields-bt legs morph-def") < r.stdout.index("bench-physics")
    asked = {(c, m) for line in checks for c in line.split("--cases ")[1].split(" --modes")[0].split()
             for m in line.split("--modes ")[1].split()}
    assert {(c, m) for c in ("legs", "morph-def", "morph-bt") for m in ("warp", "warp:NONE", "warp:WARP_STAGED_EX", "jax")} \
        <= asked
    assert len(_commands(_run(tmp_path, "warp-ab").stdout)) == 5  # no EXP_DIR: no bench-physics


def test_warp_ab_verdict_adopts_the_merged_step_only_faster_and_within_the_floor(tmp_path):
    """scripts/warp_ab_verdict.py: adopt when merged is >= 5 % faster at every size and ranks genomes as a repeat
    of today's step does; keep separate when either fails or bench-physics is missing."""
    import json
    import sys

    def bench(body, batch, step, ms, rows="ode"):
        return {"engine": "mjx", "body": body, "batch": batch, "latency_ms": ms,
                "physics": {"step": step, "joint_compliance": rows}}

    def phys(setting, rho):
        return {"setting": setting, "reference": "warp:4/8", "spearman": rho, "median_rel_diff": 1e-4}

    fast = [bench("sq", 3000, "warp-separate", 0.74), bench("sq", 3000, "warp-merged", 0.60),
            bench("sq", 9000, "warp-separate", 1.14), bench("sq", 9000, "warp-merged", 1.00),
            bench("def", 3000, "warp-separate", 0.90, rows="ode_rows")]  # ode_rows' cost line: not a pair
    cases = {"adopt": (fast + [phys("warp_merged:4/8", 0.9995), phys("warp:4/8", 0.9999)], 0),
             "slow at 9000": (fast[:3] + [bench("sq", 9000, "warp-merged", 1.12), phys("warp_merged:4/8", 1.0),
                                          phys("warp:4/8", 1.0)], 1),
             "ranks apart": (fast + [phys("warp_merged:4/8", 0.95), phys("warp:4/8", 0.9999)], 1),
             "not judged": (fast, 1)}
    for name, (recs, code) in cases.items():
        f = tmp_path / f"{name}.jsonl"
        f.write_text("".join(json.dumps(r) + "\n" for r in recs))
        r = subprocess.run([sys.executable, str(ROOT / "scripts/warp_ab_verdict.py"), str(f)], capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == code, (name, r.stdout, r.stderr)
        assert r.stdout.splitlines()[-1] == ("warp-ab: adopt sim.warp_step = merged" if code == 0
                                             else "warp-ab: keep sim.warp_step = separate"), name
    assert "sq 3000 worlds: merged 0.600 / separate 0.740 ms per step (0.811x)" in r.stdout
    # --step split judges split's records (merged's are not its pairs)
    split = [dict(b, physics={**b["physics"], "step": b["physics"]["step"].replace("merged", "split")}) for b in fast]
    f = tmp_path / "split.jsonl"
    f.write_text("".join(json.dumps(r) + "\n" for r in split + [phys("warp_split:4/8", 0.9995), phys("warp:4/8", 0.9999)]))
    for step, code in (("split", 0), ("merged", 1)):
        r = subprocess.run([sys.executable, str(ROOT / "scripts/warp_ab_verdict.py"), str(f), "--step", step],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == code, (step, r.stdout, r.stderr)
    assert r.stdout.splitlines()[-1] == "warp-ab: keep sim.warp_step = separate"


def test_warp_ab_verdict_judges_xla_recording_the_warp_calls_with_and_without_its_loop_flags(tmp_path):
    """warp_ab_verdict.py --graph xla | xla-loops: sim.warp_graph = xla against Warp's graphs on the split step, the
    candidate's records told apart by "+WHILE" in their xla_flags (the baseline's never have it), bench-physics of
    warp_xla:4/8 against warp_split:4/8 and its repeat; adopt names what the lanes need beside the field."""
    loops = "--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL --xla_gpu_graph_min_graph_size=1"

    def bench(batch, graph, ms, flags=""):
        return {"engine": "mjx", "body": "sq", "batch": batch, "latency_ms": ms, "xla_flags": flags,
                "physics": {"step": "warp-split", "solver_loop": "fixed" if graph == "xla" else "conditional",
                            "graph": graph, "joint_compliance": "ode"}}

    phys = [{"setting": s, "reference": "warp_split:4/8", "spearman": rho, "median_rel_diff": 1e-4, "xla_flags": loops}
            for s, rho in (("warp_xla:4/8", 0.975), ("warp_split:4/8", 0.978))]
    recs = [bench(3000, "warp", 0.70), bench(9000, "warp", 1.08),        # the default
            bench(3000, "xla", 0.69), bench(9000, "xla", 1.07),          # XLA's graphs alone: ~1 % faster
            bench(3000, "xla", 0.40, loops), bench(9000, "xla", 0.80, loops)]  # and over the loops: 26-43 %
    f = tmp_path / "graph-ab.jsonl"
    f.write_text("".join(json.dumps(r) + "\n" for r in recs + phys))
    out = {}
    for graph in ("xla", "xla-loops"):
        r = subprocess.run([sys.executable, str(ROOT / "scripts/warp_ab_verdict.py"), str(f), "--graph", graph],
                           capture_output=True, text=True, timeout=60)
        out[graph] = (r.returncode, r.stdout.splitlines())
    assert out["xla"][0] == 1 and out["xla"][1][-1] == "warp-ab: keep sim.warp_graph = warp"
    assert "sq 3000 worlds: xla 0.690 / warp 0.700 ms per step (0.986x)" in out["xla"][1][0]
    assert out["xla-loops"][0] == 0 and out["xla-loops"][1][-1] == (
        "warp-ab: adopt sim.warp_graph = xla (with sim.warp_solver_loop = fixed, XLA_FLAGS +WHILE command buffers)")
    assert "sq 3000 worlds: xla 0.400 / warp 0.700 ms per step (0.571x)" in out["xla-loops"][1][0]
    f.write_text("".join(json.dumps(r) + "\n" for r in recs + [dict(phys[0], spearman=0.90), phys[1]]))
    r = subprocess.run([sys.executable, str(ROOT / "scripts/warp_ab_verdict.py"), str(f), "--graph", "xla-loops"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "under the run-to-run floor" in r.stdout  # faster, but its ranks part


def test_warp_ab_verdict_judges_the_fixed_solver_loop_on_the_split_step(tmp_path):
    """warp_ab_verdict.py --solver-loop fixed: fixed against conditional where both run the split step (a separate
    step's records are not its pairs), bench-physics of warp_split_fixed:4/8 and a warp_split:4/8 repeat against
    warp_split:4/8; adopt names sim.warp_solver_loop."""
    import json
    import sys

    def bench(batch, loop, ms, step="warp-split"):
        return {"engine": "mjx", "body": "sq", "batch": batch, "latency_ms": ms,
                "physics": {"step": step, "solver_loop": loop, "joint_compliance": "ode"}}

    def phys(setting, rho):
        return {"setting": setting, "reference": "warp_split:4/8", "spearman": rho, "median_rel_diff": 1e-4}

    recs = [bench(3000, "conditional", 0.70), bench(3000, "fixed", 0.62), bench(9000, "conditional", 1.10),
            bench(9000, "fixed", 1.00), bench(9000, "conditional", 0.50, step="warp-separate")]
    cases = {"adopt": (recs + [phys("warp_split_fixed:4/8", 0.97), phys("warp_split:4/8", 0.974)], 0),
             "ranks apart": (recs + [phys("warp_split_fixed:4/8", 0.90), phys("warp_split:4/8", 0.974)], 1),
             "slow": ([dict(r, latency_ms=0.69) if r["physics"]["solver_loop"] == "fixed" else r for r in recs]
                      + [phys("warp_split_fixed:4/8", 0.97), phys("warp_split:4/8", 0.974)], 1)}
    for name, (rs, code) in cases.items():
        f = tmp_path / f"{name}.jsonl"
        f.write_text("".join(json.dumps(r) + "\n" for r in rs))
        r = subprocess.run([sys.executable, str(ROOT / "scripts/warp_ab_verdict.py"), str(f), "--solver-loop", "fixed"],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == code, (name, r.stdout, r.stderr)
        assert r.stdout.splitlines()[-1] == ("warp-ab: adopt sim.warp_solver_loop = fixed" if code == 0
                                             else "warp-ab: keep sim.warp_solver_loop = conditional"), name
        if name == "adopt":
            assert "sq 9000 worlds: fixed 1.000 / conditional 1.100 ms per step (0.909x)" in r.stdout


def test_warp_ab_verdict_judges_the_chunk_step_against_split(tmp_path):
    """warp_ab_verdict.py --step chunk: chunk against split, the default it would replace, both at float32 (a
    separate step's records and TF32 ones are not its pairs), bench-physics of warp_chunk:4/8 and a warp_split32:4/8
    repeat against warp_split32:4/8."""
    import json
    import sys

    def bench(batch, step, ms, matmul="float32"):
        return {"engine": "mjx", "body": "sq", "batch": batch, "latency_ms": ms,
                "physics": {"step": step, "matmul": matmul}}

    def phys(setting, rho):
        return {"setting": setting, "reference": "warp_split32:4/8", "spearman": rho, "median_rel_diff": 1e-4}

    recs = [bench(3000, "warp-split", 0.70), bench(3000, "warp-chunk", 0.50), bench(9000, "warp-split", 1.09),
            bench(9000, "warp-chunk", 0.90), bench(3000, "warp-separate", 0.40), bench(3000, "warp-split", 0.4, "default")]
    for name, rho, code in (("adopt", 0.97, 0), ("ranks apart", 0.80, 1)):
        f = tmp_path / f"{name}.jsonl"
        f.write_text("".join(json.dumps(r) + "\n" for r in recs + [phys("warp_chunk:4/8", rho),
                                                                    phys("warp_split32:4/8", 0.974)]))
        r = subprocess.run([sys.executable, str(ROOT / "scripts/warp_ab_verdict.py"), str(f), "--step", "chunk"],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == code, (name, r.stdout, r.stderr)
        assert r.stdout.splitlines()[-1] == ("warp-ab: adopt sim.warp_step = chunk" if code == 0
                                             else "warp-ab: keep sim.warp_step = split"), name
        assert "sq 3000 worlds: chunk 0.500 / split 0.700 ms per step (0.714x)" in r.stdout
    # --speed (chunk-ab's first look, after sq's bench): the times alone decide whether the physics is measured next
    for name, ms9000, code in (("faster", 0.90, 0), ("slower at 9,000", 1.10, 1)):
        f = tmp_path / f"speed-{name}.jsonl"
        f.write_text("".join(json.dumps(r) + "\n" for r in recs[:3] + [bench(9000, "warp-chunk", ms9000)]))
        r = subprocess.run([sys.executable, str(ROOT / "scripts/warp_ab_verdict.py"), str(f), "--step", "chunk",
                            "--speed"], capture_output=True, text=True, timeout=60)
        assert r.returncode == code, (name, r.stdout, r.stderr)
        assert r.stdout.splitlines()[-1] == ("warp-ab: chunk faster at every size: measure its physics" if code == 0
                                             else "warp-ab: chunk not 5% faster at every size: keep sim.warp_step = split")
        assert "bench-physics" not in r.stdout
    # A run that captured its chunk's graph once (bench's warp_host_runs 1, its host time 400 ms over 2,000 steps, 0.2
    # ms a step) pays it once per generation's 12,000 steps: judged at 0.5 - 0.2 + 0.033 ms, not 0.5; a capture on
    # every call (40 a run) is a cost of every call, judged as measured.
    def chunk(ms, runs, host_ms):
        return {**bench(3000, "warp-chunk", ms), "steps": 2000, "warp_host_runs": runs, "warp_host_ms": host_ms}

    for runs, judged, code in ((1, 0.500 - 0.200 + 400 / 12000, 0), (40, 0.700, 1)):
        f = tmp_path / f"captures-{runs}.jsonl"
        f.write_text(json.dumps(bench(3000, "warp-split", 0.70)) + "\n" + json.dumps(chunk(0.5 if runs == 1 else 0.7,
                                                                                          runs, 400.0)) + "\n")
        r = subprocess.run([sys.executable, str(ROOT / "scripts/warp_ab_verdict.py"), str(f), "--step", "chunk",
                            "--speed"], capture_output=True, text=True, timeout=60)
        assert r.returncode == code, (runs, r.stdout, r.stderr)
        assert f"sq 3000 worlds: chunk {judged:.3f} / split 0.700 ms per step" in r.stdout, r.stdout
        assert ("over a generation's 12,000 steps; the bench's own 0.500 / 0.700" in r.stdout) == (runs == 1)


def test_paper_evaluate_re_runs_each_finished_conditions_winners(tmp_path):
    """gpu_run.sh paper-evaluate [CONDITIONS]: `evaluate` of each named condition's winners (default the five
    finished), 8 starts at joint noise 1e-6 rad, valid command lines."""
    _carry(tmp_path)
    for args, conds in (((), ["def", "sq", "sq-r", "bt", "bt-r"]), (("sq-p,bt-p",), ["sq-p", "bt-p"])):
        r = _run(tmp_path, "paper-evaluate", *args)
        assert r.returncode == 0, r.stderr
        parsed = [cli._parser().parse_args(c) for c in _commands(r.stdout)]
        assert [(a.command, Path(a.run_dir).name, a.trials, a.noise) for a in parsed] == \
            [("evaluate", c, 8, 1e-6) for c in conds]
        assert {Path(a.run_dir).parent.as_posix() for a in parsed} == {"results/paper"}  # no lanes' copy here
    (tmp_path / "stash/paper").mkdir(parents=True)  # the lanes' copy, once a lanes call made it: written there
    r = _run(tmp_path, "paper-evaluate", "def")
    assert [Path(a.run_dir) for a in map(cli._parser().parse_args, _commands(r.stdout))] == [tmp_path / "stash/paper/def"]
    # what comes back: each named condition's evaluate records, as results/paper/... for `tar xzf` in the repository
    p = tmp_path / "p"
    for f in ("def/run_000/fall_rate.json", "def/run_001/fall_rate.json", "def/fall_rates.json", "sq/run_000/fall_rate.json",
              "bt/run_000/fall_rate.json", "def/run_000/winner.json"):
        (p / f).parent.mkdir(parents=True, exist_ok=True)
        (p / f).write_text("{}")
    fn = re.search(r"^paper_files\(\) \{.*?^\}", SCRIPT.read_text(), re.S | re.M).group(0)
    subprocess.run(["bash", "-c", f"{fn}\npaper_files {p} def,sq {tmp_path}/e.tgz"], check=True, timeout=60)
    with tarfile.open(tmp_path / "e.tgz") as t:
        assert sorted(t.getnames()) == ["results/paper/def/fall_rates.json", "results/paper/def/run_000/fall_rate.json",
                                        "results/paper/def/run_001/fall_rate.json", "results/paper/sq/run_000/fall_rate.json"]


def test_gpu_tests_job_runs_the_gpu_marked_tests(tmp_path):
    """gpu_run.sh gpu-tests first runs warp_batch_check at the failed test's 64 worlds, at XLA's default optimisation
    (the protocol's leg fields first), then selects the tests marked gpu (skipped on this CPU), which exist, then the
    64 worlds under MPS at the failed run's memory fraction."""
    import sys

    _carry(tmp_path)
    r = _run(tmp_path, "gpu-tests")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    checks = [i for i, line in enumerate(lines) if "scripts/evidence/warp_batch_check.py --worlds 64 --alone 8" in line]
    pytest_at = [i for i, line in enumerate(lines) if line.startswith("pytest ")]
    assert len(checks) == 2 and pytest_at and checks[0] < pytest_at[-1] < checks[1], r.stdout
    full, mps = (lines[i] for i in checks)
    assert full.startswith("MJX_BIPED_TEST_FULL_OPT=1 python") and "--cases legs morph-def morph-bt --modes warp" in full
    assert "--record" not in full  # make_trajectories' own default: stacked from the carry
    # after the tests, as the failed run: under MPS (started where it can be) at a memory fraction of 0.08
    assert mps.startswith("XLA_PYTHON_CLIENT_MEM_FRACTION=0.08 MJX_BIPED_TEST_FULL_OPT=1 python")
    assert mps.endswith("--cases legs morph-def --modes warp")
    assert [line for line in lines if "warp_batch_check.py" in line][-1] == mps
    cmd = shlex.split([line for line in r.stdout.splitlines() if line.startswith("pytest ")][-1])
    assert cmd[1:3] == ["-m", "gpu"]
    args = [a for a in cmd[1:] if a not in ("-v", "-s")]
    col = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", *args], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    names = [line for line in col.stdout.splitlines() if "::" in line]
    assert len(names) >= 2 and all("on_the_gpu" in n for n in names), col.stdout[-2000:]
    # SIDE=1, beside the lanes: the same checks and tests in their MPS at a tenth of the memory, no MPS repeat of its
    # own, and its files back as one archive in $OUT (the device tool's 8 files beside the lanes' 6)
    side = _run(tmp_path, "gpu-tests", env={"SIDE": "1"}).stdout.splitlines()
    runs = [line for line in side if "warp_batch_check.py" in line or "pytest " in line]
    assert len(runs) == 2 and all(line.startswith("XLA_PYTHON_CLIENT_MEM_FRACTION=0.1 ") for line in runs), side
    assert runs[0].removeprefix("XLA_PYTHON_CLIENT_MEM_FRACTION=0.1 ") == full
    assert side[-1] == f"tar czf {tmp_path / 'out'}/gpu-tests.tgz -C {tmp_path / 'stash'}/gpu-tests ."


def test_warp_diag_takes_the_zero_states_apart_one_setting_per_process(tmp_path):
    """gpu_run.sh warp-diag (round 2): the failing setting (64 worlds, XLA's default optimisation) with its HLO dumped,
    then one change per process: 16 worlds, -O0 (dumped), graph mode NONE, qpos stacked before each step,
    sim.warp_graph = xla with the fixed loop, the three-call step, the evolution's own path over 0.25 s, MJX-JAX at
    full float32; each case once."""
    _carry(tmp_path)
    r = _run(tmp_path, "warp-diag")
    assert r.returncode == 0, r.stderr
    lines = [line for line in r.stdout.splitlines() if "warp_batch_check.py" in line]
    cmds = [shlex.split(line) for line in lines]
    assert len(cmds) == 9, r.stdout
    env = [dict(w.split("=", 1) for w in c[: c.index("python")]) for c in cmds]
    assert ["MJX_BIPED_TEST_FULL_OPT" in e for e in env] == [True, True, False] + [True] * 6
    dumps = [e.get("CHECK_XLA", "") for e in env]
    assert [d.split()[0].rsplit("/", 1)[-1] if d else None for d in dumps] == ["full-64", None, "O0-64"] + [None] * 6
    assert all("--xla_dump_hlo_module_re=.*trajectories.*" in d for d in dumps if d)
    assert [c[c.index("--worlds") + 1] for c in cmds] == ["64", "16"] + ["64"] * 7
    cases = [c[c.index("--cases") + 1: c.index("--modes")] for c in cmds]
    assert cases == [["morph-def"]] * 7 + [["fitness-def"], ["morph-def"]]
    assert [c[c.index("--modes") + 1:] for c in cmds] == \
        [["warp"]] * 3 + [["warp:NONE"]] + [["warp"]] * 4 + [["jax@highest"]]
    # each line names the stacking it takes apart: "after" (the failing one) but for the line of the fix and the
    # evolution's path, which stacks nothing
    assert [c[c.index("--record") + 1] if "--record" in c else None for c in cmds] == \
        ["after"] * 4 + ["before", "after", "after", None, "after"]
    sets = [[c[k + 1] for k, x in enumerate(c) if x == "--set"] for c in cmds]
    assert sets[5] == ["sim.warp_graph=xla", "sim.warp_solver_loop=fixed"] and sets[6] == ["sim.warp_step=separate"]
    assert sets[7] == ["sim.lifetime=0.25"] and not any(sets[k] for k in (0, 1, 2, 3, 4, 8))
    over = dict(config.parse_override(x) for x in sets[5])
    assert config.resolve(overrides={"sim.impl": "warp", **over}).sim.warp_graph == "xla"


def test_matmul_ab_benches_both_precisions_on_both_implementations(tmp_path):
    """gpu_run.sh matmul-ab: the sq bench at 3,000 and 9,000 worlds with sim.matmul default and float32, on MJX-JAX
    and on MJX-Warp, every record into matmul-ab.jsonl."""
    _carry(tmp_path)
    r = _run(tmp_path, "matmul-ab")
    assert r.returncode == 0, r.stderr
    cmds = _commands(r.stdout)
    got = [(c[c.index("--set", c.index("--no-native")) + 1], c[-3]) for c in cmds]
    assert got == [("sim.impl=jax", "sim.matmul=default"), ("sim.impl=jax", "sim.matmul=float32"),
                   ("sim.impl=warp", "sim.matmul=default"), ("sim.impl=warp", "sim.matmul=float32")], cmds
    assert all(c[0] == "bench" and c[c.index("--batches") + 1: c.index("--batches") + 3] == ["3000", "9000"]
               and c[-1].endswith("matmul-ab.jsonl") for c in cmds)


def test_morph_study_runs_the_full_size_study_side_by_side_for_its_minutes(tmp_path):
    """gpu_run.sh morph-study MINUTES: scripts/morph_study.sh at the paper's size, its conditions side by side
    (LANES) for MINUTES, in the machine's copy of results/paper-morph, with the options given."""
    _carry(tmp_path)
    r = _run(tmp_path, "morph-study", "7.5", "--", "--set", "sim.impl=jax")
    assert r.returncode == 0, r.stderr
    line = [x for x in r.stdout.splitlines() if "morph_study.sh" in x][-1]
    env = dict(w.split("=", 1) for w in shlex.split(line) if "=" in w and not w.startswith("sim."))
    assert env["SIZE"] == "full" and env["LANES"] == "1" and env["MAX_MINUTES"] == "7.5"
    assert float(env["XLA_PYTHON_CLIENT_MEM_FRACTION"]) * 3 <= 0.8  # three processes on one GPU
    assert line.split("scripts/morph_study.sh ")[1] == f"{tmp_path / 'stash' / 'paper-morph'} --set sim.impl=jax"


def test_a_measurement_keeps_its_xla_programs_apart_from_the_protocols_caches(tmp_path):
    """A measurement job builds its XLA programs in a cache of its own and shares Warp's kernels, so that what the
    lanes send back to the next machine (keep_cache, at most the tool's file size) is the protocol's own programs."""
    _carry(tmp_path)
    stash = tmp_path / "stash"
    r = _run(tmp_path, "loop-ab")
    assert r.returncode == 0, r.stderr
    assert f"XLA's cache for this job: {stash / 'cache-measure'} (Warp's: {stash / 'cache' / 'warp'})" in r.stderr
    for job in (["lanes", "1", "def"], ["morph-study", "1"]):
        r = _run(tmp_path, *job)
        assert r.returncode == 0 and "cache-measure" not in r.stdout + r.stderr, r.stdout + r.stderr


def test_winners_eval_re_evaluates_the_finished_winners_on_warp_at_both_matmul_precisions(tmp_path):
    """gpu_run.sh winners-eval [CONDITIONS]: winners_chaos.py on the protocol's finished conditions on MJX-Warp, no
    native replays, sim.matmul default then float32, each into its own records; the conditions can be named."""
    _carry(tmp_path)
    r = _run(tmp_path, "winners-eval")
    assert r.returncode == 0, r.stderr
    cmds = [shlex.split(line)[1:] for line in r.stdout.splitlines() if "winners_chaos.py" in line]
    assert [c[0] for c in cmds] == ["scripts/evidence/winners_chaos.py"] * 2
    for c, mm in zip(cmds, ("default", "float32")):
        opt = {c[k]: c[k + 1] for k in range(1, len(c) - 1) if c[k].startswith("--") and not c[k + 1].startswith("--")}
        assert opt["--exp"] == "results/paper" and opt["--conditions"] == "def,sq,sq-r,bt,bt-r"
        assert opt["--impl"] == "warp" and "--no-native" in c and opt["--set"] == f"sim.matmul={mm}"
        assert opt["--out"].endswith(f"winners-eval/warp-{mm}") and opt["--trials"] == "8"
        config.parse_override(opt["--set"])  # a valid override
    r = _run(tmp_path, "winners-eval", "sq,sq-r")
    assert all("--conditions sq,sq-r " in line for line in r.stdout.splitlines() if "winners_chaos.py" in line)


def test_resume_exp_continues_a_kept_experiment_for_its_minutes(tmp_path):
    """gpu_run.sh resume-exp DIR M: mjx-biped resume DIR --max-minutes M (a valid command line of the CLI)."""
    _carry(tmp_path)
    r = _run(tmp_path, "resume-exp", "results/fidelity/project-long-bt", "4.5")
    assert r.returncode == 0, r.stderr
    (cmd,) = _commands(r.stdout)
    assert cmd == ["resume", "results/fidelity/project-long-bt", "--max-minutes", "4.5"]
    args = cli._parser().parse_args(cmd)
    assert args.command == "resume" and args.max_minutes == 4.5
    assert _run(tmp_path, "resume-exp", "results/x").returncode != 0  # MINUTES missing: said


def _tgz(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return buf.getvalue()


def test_carried_compile_caches_start_a_bare_machine_warm(tmp_path):
    """.carry/cache/cache.tgz (what a lanes call brought back) is unpacked into the machine's cache once."""
    _carry(tmp_path)
    (tmp_path / "carry/cache").mkdir()
    (tmp_path / "carry/cache/cache.tgz").write_bytes(_tgz({"warp/k.cubin": b"kernel", "jit_prog-abc": b"xla"}))
    r = _run(tmp_path, "unpack", parts=("g1", "cache"))
    assert r.returncode == 0, r.stderr
    cache = tmp_path / "stash/cache"
    assert (cache / "warp/k.cubin").read_bytes() == b"kernel" and (cache / "jit_prog-abc").read_bytes() == b"xla"
    assert "compile caches unpacked" in r.stdout
    (cache / "warp/k.cubin").write_bytes(b"built here")  # a later call on the warm machine keeps what it built
    r = _run(tmp_path, "unpack", parts=("g1", "cache"))
    assert r.returncode == 0 and (cache / "warp/k.cubin").read_bytes() == b"built here"
    (tmp_path / "carry/cache/cache.tgz").write_bytes(b"not an archive")
    (cache / ".carried").unlink()
    r = _run(tmp_path, "unpack", parts=("g1", "cache"))
    assert r.returncode == 0 and "not a readable archive" in r.stdout


def test_the_machines_compile_caches_come_back_within_the_tools_file_limit(tmp_path):
    """gpu_run.sh cache (and every lanes call): $OUT/cache.tgz holds the caches; where all of them would pass the
    15 MiB a file may bring back, Warp's kernels and the newest of XLA's programs that fit beside them; nothing (said
    so) when Warp's kernels alone would."""
    _carry(tmp_path)
    cache = tmp_path / "stash/cache"
    (cache / "warp").mkdir(parents=True)
    (cache / "warp/k.cubin").write_bytes(b"kernel")
    (cache / "warp/k.cu").write_bytes(b"source")  # Warp's generated source: not needed to load k.cubin
    (cache / "jit_prog-abc-cache").write_bytes(b"xla")
    (cache / ".carried").touch()
    r = _run(tmp_path, "cache")
    assert r.returncode == 0, r.stderr
    with tarfile.open(tmp_path / "out/cache.tgz") as tar:
        names = {n.lstrip("./") for n in tar.getnames()}
    assert {"warp/k.cubin", "jit_prog-abc-cache"} <= names and ".carried" not in names and "warp/k.cu" not in names
    rng = np.random.default_rng(1)  # incompressible programs: 16 MiB (past the limit), then two of 8 MiB
    (cache / "jit_prog-big-cache").write_bytes(rng.bytes(16 * 1024 * 1024))
    for k, name in enumerate(("jit_prog-old-cache", "jit_prog-new-cache")):
        (cache / name).write_bytes(rng.bytes(8 * 1024 * 1024))
        os.utime(cache / name, (1e9 + k, 1e9 + k))  # "new" the newer of the two, both older than abc and big
    r = _run(tmp_path, "cache")
    with tarfile.open(tmp_path / "out/cache.tgz") as tar:
        names = {n.lstrip("./") for n in tar.getnames()}
    # Warp's kernels, then newest first what fits: abc and new (big and old would pass the limit)
    assert {"warp/k.cubin", "jit_prog-abc-cache", "jit_prog-new-cache"} <= names, names
    assert not names & {"jit_prog-big-cache", "jit_prog-old-cache"}
    assert "(warp and the newest 2 of 4 XLA programs," in r.stdout
    assert (tmp_path / "out/cache.tgz").stat().st_size <= 15 * 1024 * 1024
    (cache / "warp/big.cubin").write_bytes(rng.bytes(16 * 1024 * 1024))
    r = _run(tmp_path, "cache")
    assert r.returncode == 0 and not (tmp_path / "out/cache.tgz").exists() and "not kept" in r.stdout


def test_lanes_ab_runs_both_layouts_and_sets_their_rates_side_by_side(tmp_path):
    """gpu_run.sh lanes-ab: the body groups, then sq, sq-r, bt, bt-r apart (each -p beside its source), both
    continuing the protocol; each half's logs in one archive, the rates in lanes-ab.md (within the tool's 8 files)."""
    _carry(tmp_path)
    r = _run(tmp_path, "lanes-ab", "3", "--", "--set", "sim.impl=warp")
    assert r.returncode == 0, r.stderr
    only = [c[c.index("--only") + 1] for c in (shlex.split(line) for line in r.stdout.splitlines()) if "--only" in c]
    assert only == ["sq,sq-r,sq-p", "bt,bt-r,bt-p", "sq,sq-p", "sq-r", "bt,bt-p", "bt-r"]
    assert all("--max-minutes 3 --set sim.impl=warp" in line for line in r.stdout.splitlines() if "--only" in line)
    out = tmp_path / "out"
    assert {p.name for p in out.iterdir()} == {"ab-a.tgz", "ab-b.tgz", "lanes-ab.md"}


def _lane_log(path: Path, conds: list[str], secs: list[float]) -> None:
    lines = [f"== resuming {', '.join(conds)} =="]
    for g, s in enumerate(secs, start=100):
        for c in conds:
            tag = f"[{c}] " if len(conds) > 1 else ""
            lines.append(f"{tag}gen  {g}/500  best   80.000  mean   20.000  fell    0/3000    {s:.2f} s/gen  ETA 1:00:00")
    path.write_text("\n".join(lines) + "\n")


def test_lanes_rate_counts_condition_generations_per_minute(tmp_path):
    """scripts/lanes_rate.py: a lane's first generation (its compile) left out, then conditions per generation x 60
    / the median s/gen; the second call against the first, adopted at >= 10 % more."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("lanes_rate", ROOT / "scripts" / "lanes_rate.py")
    lr = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(lr)
    a, b = tmp_path / "ab-a", tmp_path / "ab-b"
    a.mkdir(), b.mkdir()
    _lane_log(a / "lane-0.log", ["sq", "sq-r"], [80.0, 20.0, 20.0, 21.0])
    _lane_log(a / "lane-1.log", ["bt", "bt-r"], [80.0, 20.0, 20.0])
    for i, c in enumerate(["sq", "sq-r", "bt", "bt-r"]):
        _lane_log(b / f"lane-{i}.log", [c], [70.0, 15.0, 15.0])
    lanes, total = lr.call_rate(a)
    assert [x["conditions"] for x in lanes] == [2, 2] and lanes[0]["s_per_gen"] == 20.0 and total == pytest.approx(12.0)
    assert lr.call_rate(b)[1] == pytest.approx(16.0)
    text = lr.report([a, b])
    assert "1.333x (adopt it" in text
    _lane_log(b / "lane-3.log", ["bt-r"], [70.0])  # one generation only: no steady rate, left out
    assert lr.call_rate(b)[1] == pytest.approx(12.0) and "keep ab-a" in lr.report([a, b])


HLO_LOOP = """HloModule m

%fused_computation.1 (param_0: f32[10,4], param_1: s32[], param_2: f32[4]) -> f32[10,4] {
  %param_0 = f32[10,4]{1,0} parameter(0)
  %param_2 = f32[4]{0} parameter(2)
  %bitcast.1 = f32[1,4]{1,0} bitcast(%param_2)
  %param_1 = s32[] parameter(1)
  %constant.0 = s32[] constant(0)
  ROOT %dynamic-update-slice.1 = f32[10,4]{1,0} dynamic-update-slice(%param_0, %bitcast.1, %param_1, %constant.0)
}

%body (arg: (s32[], f32[4], f32[10,4])) -> (s32[], f32[4], f32[10,4]) {
  %arg = (s32[], f32[4]{0}, f32[10,4]{1,0}) parameter(0)
  %gte.0 = s32[] get-tuple-element(%arg), index=0
  %gte.1 = f32[4]{0} get-tuple-element(%arg), index=1
  %gte.2 = f32[10,4]{1,0} get-tuple-element(%arg), index=2
  %cc = (f32[4]{0}, f32[4]{0}) custom-call(%gte.1), custom_call_target="ffi_step", output_to_operand_aliasing={{0}: (0, {})}
  %out1 = f32[4]{0} get-tuple-element(%cc), index=1
  %dus_fusion = f32[10,4]{1,0} fusion(%gte.2, %gte.0, %out1), kind=kLoop, calls=%fused_computation.1
  ROOT %t = (s32[], f32[4]{0}, f32[10,4]{1,0}) tuple(%gte.0, %out1, %dus_fusion)
}
"""


def test_hlo_aliasing_traces_a_scan_outputs_update_to_a_custom_calls_unaliased_output(tmp_path, monkeypatch):
    """scripts/evidence/hlo_aliasing.py (read on warp-diag's HLO dumps): a custom call whose output 1 is not aliased
    to an operand, and a scan's stacked output (a dynamic-update-slice fusion) updated from it through the fusion's
    parameter and a bitcast; the aliased output 0 beside it is said so."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("hlo_aliasing", ROOT / "scripts" / "evidence" / "hlo_aliasing.py")
    ha = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "hlo_aliasing", ha)  # its dataclass looks its module up
    spec.loader.exec_module(ha)
    f = tmp_path / "m.txt"
    f.write_text(HLO_LOOP)
    assert ha.report(f)[1:] == [
        "body: custom-call %cc (ffi_step): 1 of 2 outputs aliased; not: [1]",
        "body: dynamic-update-slice in %dus_fusion f32[10,4]{1,0}: update <- output 1 of custom-call %cc (NOT aliased)"]
    f.write_text(HLO_LOOP.replace("index=1\n  %dus", "index=0\n  %dus"))
    assert ha.report(f)[-1].endswith("update <- output 0 of custom-call %cc (aliased to an operand)")


def test_split_back_parts_an_archive_past_the_tools_limit_and_leaves_a_small_one(tmp_path):
    """gpu_run.sh split_back: a file past BACK_MAX_BYTES becomes FILE.part-00, -01, ... (in order, joined byte for
    byte the file; the file itself gone, as the device tool would not bring it back); a file within it stays."""
    text = SCRIPT.read_text()
    start = text.index("split_back() {")
    fn = text[start: text.index("\n}\n", start) + 3]
    big, small = tmp_path / "paper.tgz", tmp_path / "cache.tgz"
    data = os.urandom(2500)
    big.write_bytes(data), small.write_bytes(data[:900])
    r = subprocess.run(["bash", "-c", f"set -e\nBACK_MAX_BYTES=1000\n{fn}\nsplit_back {big}\nsplit_back {small}"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    parts = sorted(tmp_path.glob("paper.tgz.part-*"))
    assert [p.name for p in parts] == ["paper.tgz.part-00", "paper.tgz.part-01", "paper.tgz.part-02"]
    assert b"".join(p.read_bytes() for p in parts) == data and not big.exists()
    assert small.read_bytes() == data[:900] and not list(tmp_path.glob("cache.tgz.part-*"))
    assert "paper.tgz split in 3 parts" in r.stdout

