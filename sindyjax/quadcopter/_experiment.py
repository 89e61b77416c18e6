"""The paper's experiment (Sections 3-4), end to end and with statistics over flights.

Simulated flights of the Rolling Spider, the measurement-noise model, and the two fits of the
paper (Listing A1, classical STLSQ; Listing A3, STLSQ masked by the template of eq 26) on the
paper's library, scored against the simulator's exact coefficients.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import _jit
from ..data._flight import Flight, add_noise
from ..identification._solver import STLSQ
from ..model._model import SINDyModel, coefficient_errors, support_metrics
from . import _library as qlib
from ._identify import paper_fit, paper_model
from ._params import QuadParams
from ._simulate import FlightConfig, simulate_batch

__all__ = ["PaperExperiment", "run_paper_experiment"]


@dataclasses.dataclass(frozen=True)
class PaperExperiment:
    """Result of :func:`run_paper_experiment` (frozen; its NumPy arrays are read-only).

    Attributes:
        flight: the noisy flight of the headline fit (seed ``seed``).
        clean_flight: the same flight without noise.
        true_xi: the simulator's exact coefficients ``(16, 12)``.
        classical_xi, masked_xi: the headline fits ``(16, 12)`` (Listing A1 and A3).
        classical_batch, masked_batch: fits on ``n_flights`` independent flights
            ``(n_flights, 16, 12)`` (the first is the headline flight).
        threshold, derivative_noise, state_noise, seed: the settings used.
        classical_model, masked_model: the headline fits as :class:`~sindyjax.SINDyModel`
            (from :func:`sindyjax.fit`; ``model.info`` records how, ``model.info.status`` whether
            the library was rank-deficient on the flight).
    """

    flight: Flight
    clean_flight: Flight
    true_xi: np.ndarray
    classical_xi: np.ndarray
    masked_xi: np.ndarray
    classical_batch: np.ndarray
    masked_batch: np.ndarray
    threshold: float
    derivative_noise: float
    state_noise: float
    seed: int
    classical_model: SINDyModel | None = None
    masked_model: SINDyModel | None = None

    def __post_init__(self):
        # Frozen all the way down: read-only copies, so no caller can edit a shared result.
        for name in ("true_xi", "classical_xi", "masked_xi", "classical_batch", "masked_batch"):
            a = np.array(getattr(self, name))
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    def status_name(self, which: str) -> str:
        """The :class:`~sindyjax.Status` name of the headline ``"classical"`` or ``"masked"``
        fit (``"successful"`` when the fit was not made here)."""
        model = self.classical_model if which == "classical" else self.masked_model
        return "successful" if model is None or model.info is None else model.info.status_name

    def metrics(self, which: str) -> dict:
        """Support and coefficient metrics of the headline ``"classical"`` or ``"masked"`` fit."""
        xi = self.classical_xi if which == "classical" else self.masked_xi
        return {**support_metrics(xi, self.true_xi), **coefficient_errors(xi, self.true_xi)}

    def statistics(self, which: str) -> dict:
        """Distribution over the ``n_flights`` flights of support size and coefficient errors."""
        batch = self.classical_batch if which == "classical" else self.masked_batch
        nnz = np.array([np.count_nonzero(x) for x in batch])
        exact = np.array([support_metrics(x, self.true_xi)["exact"] for x in batch])
        err = [coefficient_errors(x, self.true_xi) for x in batch]
        rel_f = np.array([e["relative_frobenius"] for e in err])
        worst = np.array([e["max_relative"] for e in err])
        return {
            "n_flights": int(batch.shape[0]),
            "nonzeros_mean": float(nnz.mean()),
            "nonzeros_min": int(nnz.min()),
            "nonzeros_max": int(nnz.max()),
            "exact_support_rate": float(exact.mean()),
            "relative_frobenius_median": float(np.median(rel_f)),
            "worst_coefficient_error_median": float(np.median(worst)),
            "worst_coefficient_error_max": float(worst.max()),
        }

    def to_dict(self) -> dict:
        """JSON-ready summary (the ``sindyjax reproduce --json`` payload); ``"status"`` is the
        first failed headline fit's :class:`~sindyjax.Status` name, else ``"successful"``."""
        names = [self.status_name(w) for w in ("classical", "masked")]
        out = {
            "status": next((n for n in names if n != "successful"), "successful"),
            "settings": {
                "threshold": self.threshold,
                "max_iter": 10,
                "derivative_noise": self.derivative_noise,
                "state_noise": self.state_noise,
                "seed": self.seed,
                "n_samples": int(self.flight.n_samples),
                "dt": float(np.diff(np.asarray(self.flight.t)[:2])[0]),
            },
            "true_xi": self.true_xi.tolist(),
        }
        for which in ("classical", "masked"):
            xi = self.classical_xi if which == "classical" else self.masked_xi
            out[which] = {
                "status": self.status_name(which),
                "xi": xi.tolist(),
                "equations": paper_model(xi).equations(precision=4),
                "metrics": self.metrics(which),
                "statistics": self.statistics(which),
            }
        return out


def run_paper_experiment(
    seed: int = 0,
    *,
    derivative_noise: float = 0.01,
    state_noise: float = 0.0,
    threshold: float = 1e-3,
    n_flights: int = 20,
    params: QuadParams | None = None,
    config: FlightConfig | None = None,
) -> PaperExperiment:
    """Simulate the paper's experiment and fit classical and masked SINDy.

    ``n_flights`` independent closed-loop flights (10 s, 2001 samples, take-off and climb to
    1.5 m with excitation on all four inputs) are simulated in one vmapped call, the measurement
    noise model is applied (relative to each channel's standard deviation; default 1%
    derivative noise, as from a differentiated IMU, and exact states), and Listing A1 (classical)
    and Listing A3 (masked with GenesisXi's template) are fitted on each with
    ``sj.STLSQ(threshold)`` (10 iterations) and the paper's library; the headline fits on
    flight 0 (seed ``seed``) are :func:`sindyjax.fit` calls (:func:`paper_fit`).

    Raises:
        ValueError: for a negative noise level, a negative threshold or ``n_flights < 1``.
    """
    if n_flights < 1:
        raise ValueError(f"n_flights must be at least 1; got {n_flights}.")
    if threshold < 0:
        raise ValueError(f"threshold must be non-negative; got {threshold}.")
    params = QuadParams() if params is None else params
    clean, noisy, clean0, noisy0, xi_true = _flights(
        np.asarray(seed), n_flights, params, config, float(state_noise), float(derivative_noise)
    )
    solver = STLSQ(float(threshold))
    # The headline fits are sindyjax's one fit (sj.fit via paper_fit) on flight 0, with the
    # flight's (noisy) derivatives as the left-hand side, as in the paper.
    models = {
        name: paper_fit(noisy0, solver, classical=name == "classical", derivative="given")
        for name in ("classical", "masked")
    }
    # The statistics over flights: the same solver on every flight in one compiled call. The
    # flights go through `lax.map`, not `vmap`: a vmap over Theta batches jaxlib 0.10.2's CPU
    # LAPACK kernels (QR, SVD), whose nested use of XLA's thread pool can deadlock on a 2-core
    # machine; one flight at a time keeps every factorisation unbatched.
    theta = _paper_theta_batch(noisy.x, noisy.beta)
    batches = {}
    for name, m in (("classical", None), ("masked", qlib.paper_mask())):
        batches[name] = np.asarray(_fit_flights(theta, noisy.dx, m, solver))
    return PaperExperiment(
        flight=noisy0,
        clean_flight=clean0,
        true_xi=np.asarray(xi_true),
        classical_xi=np.asarray(models["classical"].xi),
        masked_xi=np.asarray(models["masked"].xi),
        classical_batch=batches["classical"],
        masked_batch=batches["masked"],
        threshold=float(threshold),
        derivative_noise=float(derivative_noise),
        state_noise=float(state_noise),
        seed=int(seed),
        classical_model=models["classical"],
        masked_model=models["masked"],
    )


_paper_theta_batch = _jit.jit(jax.vmap(qlib.paper_theta), key="vmap")


@_jit.filter_jit
def _fit_flights(theta, dxdt, mask, solver):
    """``solver`` on every flight, one at a time (``lax.map``, see :func:`paper_experiment`)."""
    return jax.lax.map(lambda a: solver.fit(a[0], a[1], mask), (theta, dxdt))


@_jit.filter_jit
def _flights(seed, n_flights, params, config, state_noise, derivative_noise):
    """``(clean, noisy)`` batches of ``n_flights`` (flight 0 uses the seed's own keys), their
    flights 0 and :func:`true_xi` of ``params``.

    One program (the seed traced, the counts and noise levels static): the keys, the noise
    draws under ``vmap``, the indexing and ``true_xi`` run eagerly were some 30 small
    programs, traced, lowered and looked up in the compilation cache on every warm
    ``sindyjax reproduce`` (about 0.4 s).
    """
    k_sim, k_noise = jax.random.split(jax.random.key(seed))
    sim_keys = jnp.concatenate(
        [k_sim[None], jax.random.split(jax.random.fold_in(k_sim, 1), n_flights - 1)]
    )
    noise_keys = jnp.concatenate(
        [k_noise[None], jax.random.split(jax.random.fold_in(k_noise, 1), n_flights - 1)]
    )
    clean = simulate_batch(sim_keys, params, config)
    noisy = jax.vmap(lambda k, f: add_noise(k, f, state=state_noise, derivative=derivative_noise))(
        noise_keys, clean
    )
    return clean, noisy, clean[0], noisy[0], qlib.true_xi(params)
