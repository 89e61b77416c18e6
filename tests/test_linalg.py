"""The core's loop-batched SVD helpers equal jax.numpy's, in value, JVP and gradient."""

import jax
import jax.numpy as jnp
import numpy as np

from sindyjax.identification._linalg import pinv, svdvals


def _batch():
    a = np.random.default_rng(0).normal(size=(6, 3, 16, 12))
    a[..., 3] = a[..., 2]  # rank-deficient: a duplicated column
    return jnp.asarray(a)


def test_values_under_nested_vmap_equal_jax_numpy():
    a = _batch()
    got = jax.jit(jax.vmap(jax.vmap(lambda x: (svdvals(x), pinv(x, 1e-10)))))(a)
    ref = jax.vmap(
        jax.vmap(lambda x: (jnp.linalg.svd(x, compute_uv=False), jnp.linalg.pinv(x, rtol=1e-10)))
    )(a)
    np.testing.assert_allclose(got[0], ref[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got[1], ref[1], rtol=1e-10, atol=1e-12)
    assert float(jnp.min(got[0][..., -1])) < 1e-12  # the duplicated column: one zero value


def test_jvp_and_vmapped_gradient_equal_jax_numpy():
    a = _batch()[0]

    def loss(f):
        return lambda x: jnp.sum(f(x) ** 2)

    ours = loss(lambda x: pinv(x, 1e-10))
    theirs = loss(lambda x: jnp.linalg.pinv(x, rtol=1e-10))
    g = jax.jit(jax.vmap(jax.grad(ours)))(a)
    ref = jnp.stack([jax.grad(theirs)(x) for x in a])
    np.testing.assert_allclose(g, ref, rtol=1e-9, atol=1e-12)
    t = jax.jvp(lambda x: pinv(x, 1e-10), (a[0],), (a[1],))[1]
    tr = jax.jvp(lambda x: jnp.linalg.pinv(x, rtol=1e-10), (a[0],), (a[1],))[1]
    np.testing.assert_allclose(t, tr, rtol=1e-9, atol=1e-12)
    # svdvals carries no derivative: a decision, not a value.
    assert float(jnp.abs(jax.grad(lambda x: svdvals(x).sum())(a[0])).max()) == 0.0
