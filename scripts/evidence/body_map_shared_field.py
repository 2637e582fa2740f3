"""The same as tests/test_warp.py's check with one mapped FIELD shared across worlds (world 0's value, as a Warp that
did not batch it would give): python scripts/evidence/body_map_shared_field.py FIELD (from the repository root)."""
import sys

sys.path.insert(0, "tests")
import jax.numpy as jnp
import test_warp as t
from mjx_biped.physics import body_genes
orig = body_genes.BodyMap.apply
field = sys.argv[1]
def apply(self, mx, genes):
    mb = orig(self, mx, genes)
    v = getattr(mb, field)
    return mb.tree_replace({field: jnp.broadcast_to(v[:1], v.shape)})
body_genes.BodyMap.apply = apply
err, shared = t._mapped_worlds_against_compiled_alone("def", 8)
print(field, "early max per world", err[:, :t.EARLY+1].max(axis=1))
