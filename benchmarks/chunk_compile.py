"""Compile time of one run chunk (``run.chunk_jit``) of the suite's 300-particle cube under
uniaxial platens, and a hash of the positions after 550 steps (the same under every XLA
option that keeps results bit for bit). XLA options are read when JAX starts: one process
per option (docs/benchmarks.md, "Test suite").

    for f in "" --xla_backend_optimization_level=1; do XLA_FLAGS="$f" python benchmarks/chunk_compile.py; done
"""
import hashlib
import time

import jax.numpy as jnp
import numpy as np

import jaxdem  # noqa: F401  (float64, the XLA CPU flag)
from jaxdem import genesis
from jaxdem import run as R
from jaxdem.bench import uniaxial_platens
from jaxdem.io import load_sample
from jaxdem.params import MicroParams
from jaxdem.timestep import critical_timestep

sample = load_sample("tests/data/cube_N300_seed0.h5")
p = MicroParams()
st = uniaxial_platens(genesis.to_state(sample, p), 0.05)
m = p.model(1.0)
m = m.replace(dt=jnp.asarray(0.5 * critical_timestep(st, m), m.dt.dtype))
t = time.perf_counter()
lowered = R.chunk_jit.lower(st, m, 1, np.int32(50))
t_lower = time.perf_counter() - t
t = time.perf_counter()
compiled = lowered.compile()
t_compile = time.perf_counter() - t
s = st
for _ in range(11):
    s, _rec = compiled(s, m, np.int32(50))
digest = hashlib.md5(np.asarray(s.particles.pos).tobytes()).hexdigest()[:12]
print(f"lower {t_lower:.2f} s, compile {t_compile:.2f} s, positions {digest}")
