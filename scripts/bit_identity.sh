#!/usr/bin/env bash
# Tiny evolutions of six conditions (def, sq-r with the leg gene, sq and sq-p preloaded from it, bt-r, the
# lateral body) from two source
# trees, compared file by file (JSON without timing/version keys, CSV bytes, every NPZ array), to show
# that a refactor changes no result:  scripts/bit_identity.sh OLD_TREE NEW_TREE [OUT]
# (e.g. OLD_TREE = a `git worktree add --detach /tmp/old <commit>`). CPU only; ~5 min per tree.
# Config fields that only NEW has (a new option, at its default in these commands) are left out of the
# comparison of configs and listed with their values.
set -euo pipefail
old=${1:?old tree} new=${2:?new tree} out=${3:-/tmp/bit-identity}
py=${PYTHON:-$(cd "$(dirname "$0")/.." && pwd)/.venv/bin/python}
mkdir -p "$out"
for side in old new; do
  tree=${!side}
  rm -rf "$out/$side"
  (cd "$tree" && export PYTHONPATH=$tree JAX_PLATFORMS=cpu &&
   "$py" -m mjx_biped.cli evolve configs/def.toml --runs 2 --set ga.population=8 --set ga.generations=3 \
       --set sim.lifetime=0.5 --out "$out/$side/def" &&
   "$py" -m mjx_biped.cli evolve configs/sq-r.toml --runs 2 --set ga.population=8 --set ga.generations=3 \
       --set sim.lifetime=0.5 --out "$out/$side/sq-r" &&
   "$py" -m mjx_biped.cli evolve configs/sq.toml --runs 2 --set ga.population=8 --set ga.generations=2 \
       --set sim.lifetime=0.5 --out "$out/$side/sq" &&
   "$py" -m mjx_biped.cli evolve configs/sq-p.toml --runs 2 --set ga.population=8 --set ga.generations=2 \
       --set sim.lifetime=0.5 --preload "$out/$side/sq" --out "$out/$side/sq-p" &&
   "$py" -m mjx_biped.cli evolve configs/bt-r.toml --runs 2 --set ga.population=8 --set ga.generations=3 \
       --set sim.lifetime=0.5 --out "$out/$side/bt-r" &&
   "$py" -m mjx_biped.cli evolve configs/def-lateral.toml --runs 1 --set ga.population=8 --set ga.generations=2 \
       --set sim.lifetime=0.3 --out "$out/$side/lat") > "$out/$side.log" 2>&1
done
"$py" - "$out/old" "$out/new" <<'PY'
import json, sys
from pathlib import Path
import numpy as np
a, b = Path(sys.argv[1]), Path(sys.argv[2])
skip = {"elapsed", "wall_s", "versions", "device", "started", "date"}
def clean(o):
    if isinstance(o, dict): return {k: clean(v) for k, v in o.items() if k not in skip}
    if isinstance(o, list): return [clean(v) for v in o]
    # a path into the side's own output (sq-p's preload source) names the same experiment on both sides
    if isinstance(o, str): return o.replace(str(b), str(a))
    return o
added = {}
def prune(new, old, at=""):
    """NEW's config less the fields OLD's lacks (options NEW added), each noted in ``added``."""
    if not (isinstance(new, dict) and isinstance(old, dict)): return new
    for k in set(new) - set(old): added[at + k] = json.dumps(new[k])
    return {k: prune(v, old[k], f"{at}{k}.") for k, v in new.items() if k in old}
def configs(fa, ja, jb):
    """The two sides of a config.json, NEW's pruned (a run's config.json holds it under "config")."""
    if fa.name == "config.json" and "config" in ja and "config" in jb: jb = {**jb, "config": prune(jb["config"], ja["config"])}
    elif fa.name == "config.json": jb = prune(jb, ja)
    return ja, jb
n = bad = 0
for fa in sorted(p for p in a.rglob("*") if p.is_file() and p.name != ".lock"):
    fb, n = b / fa.relative_to(a), n + 1
    if not fb.exists():
        same = False
    elif fa.suffix == ".json":
        ja, jb = configs(fa, json.loads(fa.read_text()), json.loads(fb.read_text()))
        same = clean(ja) == clean(jb)
    elif fa.suffix == ".npz":
        za, zb = np.load(fa), np.load(fb)
        keys = [k for k in za.files if k not in ("elapsed", "checksum")]
        cfg = lambda z: json.loads(str(z["config"]))
        same = all(k in zb.files and (clean(prune(cfg(zb), cfg(za))) == clean(cfg(za)) if k == "config"
                                      else np.array_equal(za[k], zb[k])) for k in keys)
    else:
        same = fa.read_bytes() == fb.read_bytes()
    if not same:
        bad += 1
        print("DIFFERS", fa.relative_to(a))
for k, v in sorted(added.items()): print(f"only in NEW's configs (not compared): {k} = {v}")
print(f"{n} files compared, {bad} differ")
sys.exit(1 if bad else 0)
PY
