"""When does a late peer break JAX's CPU collectives (gloo)? Two processes of 2 CPU devices each on localhost;
process 1 comes to a collective LAG seconds after process 0: the run's first collective (gloo builds the device
set's context there), or a later one, after an all-gather that opened the context with both present.

    python scripts/evidence/gloo_late_peer.py [LAG_S ...]       (default 40 150)

Prints one line per case: both processes' outcome and seconds. Flags after ``--`` go to XLA_FLAGS of both.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys

CHILD = r"""
import os, sys, time
pid, port, lag, opened = int(sys.argv[1]), sys.argv[2], float(sys.argv[3]), sys.argv[4] == "1"
import jax, numpy as np
jax.distributed.initialize(coordinator_address=f"127.0.0.1:{port}", num_processes=2, process_id=pid)
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
sh = NamedSharding(Mesh(np.array(jax.devices()), ("w",)), P("w"))
x = np.arange(8.0, dtype=np.float32)
gather = lambda: multihost_utils.process_allgather(jax.make_array_from_callback(x.shape, sh, lambda i: x[i]), tiled=True)
if opened:
    gather()
t0 = time.time()
if pid == 1:
    time.sleep(lag)
try:
    gather()
    print(f"RESULT ok {time.time() - t0:.1f} s", flush=True)
except Exception as e:
    print(f"RESULT failed {time.time() - t0:.1f} s: {str(e).splitlines()[0][:160]}", flush=True)
"""


def case(lag: float, opened: bool, flags: list[str]) -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, XLA_FLAGS=" ".join(["--xla_force_host_platform_device_count=2", *flags]))
    procs = [subprocess.Popen([sys.executable, "-c", CHILD, str(i), str(port), str(lag), str(int(opened))],
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env) for i in range(2)]
    outs = []
    for p in procs:
        try:
            out = p.communicate(timeout=lag + 420)[0]
        except subprocess.TimeoutExpired:
            p.kill()
            out = "RESULT no answer"
        res = [ln for ln in out.splitlines() if ln.startswith("RESULT")]
        outs.append(res[0][7:] if res else f"no result (exit {p.returncode})")
    return f"lag {lag:g} s, {'context opened first' if opened else 'first collective'}: " + " | ".join(
        f"process {i}: {o}" for i, o in enumerate(outs))


def main(argv: list[str]) -> None:
    flags = argv[argv.index("--") + 1:] if "--" in argv else []
    lags = [float(a) for a in (argv[:argv.index("--")] if "--" in argv else argv)] or [40.0, 150.0]
    import jax

    print(f"jax {jax.__version__}, XLA_FLAGS extra: {' '.join(flags) or '(none)'}", flush=True)
    for lag in lags:
        for opened in (False, True):
            print(case(lag, opened, flags), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
