"""Neural dynamic surface control: DSC-PE (Xu et al. 2014) and the DSC-CLASSIC baseline.

The laws are the known-gain form of Remark 9, (47)-(51), which reduces to Section IV's
(8)-(35) for g_i = 1. With n states, networks f̂_i = ŵ_iᵀ θ_i(x̄_i), first-order command
filters α_{i+1} dx_{i+1}^c/dt + x_{i+1}^c = x_{i+1}^d (10), (20):

    e_1 = x_1 - y_r,  e_i = x_i - x_i^c                                (8), (18), (28)
    x_2^d = (-f̂_1 - k_1 e_1 + dy_r/dt) / g_1                                 (9), (47)
    x_{i+1}^d = (-f̂_i - k_i e_i - g_{i-1} e_{i-1} + dx_i^c/dt) / g_i       (19), (47)
    u = (-f̂_n - k_n e_n - g_{n-1} e_{n-1} + dx_n^c/dt) / g_n                (29), (47)

DSC-PE adds compensating signals z (12), (22), (31) / (48), (50), compensated errors
ν = e - z (13), (23), (32), a serial-parallel estimator x̂ (15), (25), (34) / (49), (51)
with prediction error z_iNN = x_i - x̂_i, and the composite update (16), (26), (35):

    dŵ_i/dt = γ_i [ (ν_i + γ_zi z_iNN) θ_i - δ_i ŵ_i ]

DSC-CLASSIC (Wang & Huang 2005, the paper's comparison) keeps the control law and drives
the weights by the raw tracking error: dŵ_i/dt = γ_i e_i θ_i - γ_i δ_i ŵ_i.

A controller initialises from its first measurement (x^c(0) = x^d(0), x̂(0) = x(0),
z(0) = 0, ŵ(0) = 0); :meth:`DscController.step` then returns u and the diagnostics of
t_k and advances its states to t_{k+1} by explicit Euler. :meth:`DscController.rates`
gives the same right-hand side to a continuous-time integrator.
"""

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from cndsc_core.checks import ParameterError, positive_scalar, positive_vector
from cndsc_core.controllers import DivergenceError
from cndsc_core.rbf import RbfBank

#: ``gains_of_state(xs) -> [g_1(x̄_1), ..., g_n(x̄_n)]`` on Python floats.
GainsOfState = Callable[[list[float]], list[float]]
#: What a weight update adds to the law: the per-network drive of θ_i, dz/dt, dx̂/dt and the
#: extra diagnostics.
TrackingDrive = tuple[np.ndarray, list[float], list[float], list[float]]

__all__ = ['DscGains', 'DivergenceError', 'ControllerState', 'DscController',
           'DscPe', 'DscClassic', 'CONTROLLER_KINDS', 'max_sample_period']

#: dt must not exceed this fraction of the smallest filter constant α (Euler on (10)).
MAX_DT_OVER_ALPHA = 0.5


@dataclass(frozen=True)
class DscGains:
    """Design constants of Section VI, one value per index (a scalar is broadcast).

    Parameters
    ----------
    order : int
        n, the plant order (>= 2).
    k : float or sequence, length n
        Tracking gains k_i > 0.
    gamma : float or sequence, length n
        Adaptation rates γ_i > 0.
    delta : float or sequence, length n
        δ-modification constants δ_i > 0.
    alpha : float or sequence, length n - 1
        Command-filter time constants α_2..α_n [s], > 0.
    beta : float or sequence, length n
        Estimator gains β_i > 0 (DSC-PE only).
    gamma_z : float or sequence, length n
        Prediction-error weights γ_zi > 0 (DSC-PE only).
    """

    # Given as a float or a sequence, held as an array: __post_init__ broadcasts and checks.
    order: int
    k: np.ndarray = 20.0  # type: ignore[assignment]
    gamma: np.ndarray = 10.0  # type: ignore[assignment]
    delta: np.ndarray = 0.001  # type: ignore[assignment]
    alpha: np.ndarray = 0.005  # type: ignore[assignment]
    beta: np.ndarray = 5.0  # type: ignore[assignment]
    gamma_z: np.ndarray = 1.0  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if isinstance(self.order, bool) or not isinstance(self.order, (int, np.integer)) \
                or self.order < 2:
            raise ParameterError(f'order: must be an integer >= 2 (got {self.order!r})')
        n = int(self.order)
        for name in ('k', 'gamma', 'delta', 'beta', 'gamma_z'):
            object.__setattr__(self, name, positive_vector(name, getattr(self, name), n))
        object.__setattr__(self, 'alpha', positive_vector('alpha', self.alpha, n - 1))


def max_sample_period(gains: DscGains) -> float:
    """Largest dt [s] the sampled controller accepts: MAX_DT_OVER_ALPHA × min α."""
    return MAX_DT_OVER_ALPHA * float(np.min(gains.alpha))


@dataclass
class ControllerState:
    """Internal states of a DSC controller.

    Attributes
    ----------
    x_c : list of float, length n
        Filter outputs x_2^c..x_n^c at indices 1..n-1 (index 0 unused, kept 0).
    z : list of float, length n
        Compensating signals z_i (DSC-PE; zero for DSC-CLASSIC).
    x_hat : list of float, length n
        Serial-parallel estimates x̂_i (DSC-PE; unused for DSC-CLASSIC).
    w : ndarray, shape (N_total,)
        Stacked NN weights ŵ_1..ŵ_n.
    """

    x_c: list[float]
    z: list[float]
    x_hat: list[float]
    w: np.ndarray

    def pack(self) -> np.ndarray:
        """All states as one flat vector [x_c, z, x_hat, w]."""
        return np.concatenate([self.x_c, self.z, self.x_hat, self.w])

    @classmethod
    def unpack(cls, vector: np.ndarray, order: int) -> 'ControllerState':
        """Inverse of :meth:`pack`."""
        n = order
        return cls(vector[:n].tolist(), vector[n:2 * n].tolist(),
                   vector[2 * n:3 * n].tolist(), vector[3 * n:])


class DscController:
    """Neural DSC law (47) with command filters; subclasses set the weight update.

    Parameters
    ----------
    gains_of_state : callable
        ``gains_of_state(x) -> [g_1(x̄_1), ..., g_n(x̄_n)]``, the known gains (46),
        e.g. :meth:`cndsc_core.plants.StrictFeedbackPlant.g_list`.
    bank : cndsc_core.rbf.RbfBank
        The n networks (network i on x̄_i).
    gains : DscGains
        Design constants; ``gains.order`` must equal ``bank.order``.
    """

    kind: str | None = None
    name: str | None = None
    composite = False

    def __init__(self, gains_of_state: GainsOfState, bank: RbfBank, gains: DscGains) -> None:
        if gains.order != bank.order:
            raise ParameterError(
                f'order: gains are for n = {gains.order} but the networks for n = {bank.order}')
        self.order = gains.order
        self.gains = gains
        self.bank = bank
        self._g = gains_of_state
        self._k = gains.k.tolist()
        self._alpha = [0.0] + gains.alpha.tolist()
        self._beta = gains.beta.tolist()
        self._gamma_z = gains.gamma_z.tolist()
        self._gamma_node = gains.gamma[bank.node_network]
        self._gamma_delta_node = (gains.gamma * gains.delta)[bank.node_network]
        self.max_dt = max_sample_period(gains)
        self.state: ControllerState | None = None
        self.diagnostic_names = tuple(self._diagnostic_names())

    @property
    def center_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) per state: where the networks have centers (RbfBank.center_box)."""
        return self.bank.center_box

    def _diagnostic_names(self) -> list[str]:
        n = range(1, self.order + 1)
        names = [f'e{i}' for i in n] + [f'f_hat{i}' for i in n] + [f'w_norm{i}' for i in n]
        if self.composite:
            names += [f'{s}{i}' for s in ('nu', 'z', 'z_nn', 'x_hat') for i in n]
        return names

    def initial_state(self, x: Sequence[float] | np.ndarray) -> ControllerState:
        """States at the first measurement: x^c(0) = x^d(0) (set in :meth:`rates`), x̂(0) = x(0),
        z(0) = 0, ŵ(0) = 0."""
        n = self.order
        return ControllerState(x_c=[0.0] * n, z=[0.0] * n, x_hat=[float(v) for v in x],
                               w=np.zeros(self.bank.total_size))

    def rates(self, state: ControllerState, x: Sequence[float] | np.ndarray, y_r: float,
              dy_r: float,
              initialise: bool = False) -> tuple[float, ControllerState, list[float]]:
        """Evaluate the law at one instant.

        Parameters
        ----------
        state : ControllerState
            Controller states; with ``initialise`` its x_c is set to x^d in place.
        x : sequence of float, length n
            Measured plant state x(t).
        y_r, dy_r : float
            Reference and its derivative at t.
        initialise : bool
            Set x_{i+1}^c = x_{i+1}^d (the filters' initial condition) while evaluating.

        Returns
        -------
        u : float
            Control (47).
        derivatives : ControllerState
            d/dt of every state (x_c index 0 is 0).
        diagnostics : list of float
            Values in the order of :attr:`diagnostic_names`.
        """
        n = self.order
        xs = [float(v) for v in x]
        g = self._g(xs)
        k = self._k
        theta = self.bank.activations(np.asarray(xs))
        f_hat = self.bank.per_network_sum(state.w * theta).tolist()
        x_c = state.x_c
        e = [0.0] * n
        x_d = [0.0] * n
        dx_c = [0.0] * n
        e[0] = xs[0] - y_r  # (8)
        filter_rate = dy_r
        for i in range(n):
            if i > 0:
                e[i] = xs[i] - x_c[i]  # (18), (28)
            command = -f_hat[i] - k[i] * e[i] + filter_rate  # (9), (19), (29) / (47)
            if i > 0:
                command -= g[i - 1] * e[i - 1]
            command /= g[i]
            if i == n - 1:
                u = command
                break
            x_d[i + 1] = command
            if initialise:
                x_c[i + 1] = command  # x_{i+1}^c(0) = x_{i+1}^d(0)
            filter_rate = (command - x_c[i + 1]) / self._alpha[i + 1]  # (10), (20)
            dx_c[i + 1] = filter_rate
        if not math.isfinite(u):
            raise DivergenceError(f'u is {u} (x = {xs}, f_hat = {f_hat})')
        drive, dz, dx_hat, extra = self._tracking_drive(state, xs, u, g, e, x_c, x_d, f_hat)
        dw = self._gamma_node * drive[self.bank.node_network] * theta \
            - self._gamma_delta_node * state.w  # (16), (26), (35) or the baseline
        w_norm = np.sqrt(self.bank.per_network_sum(state.w * state.w)).tolist()
        diagnostics = e + f_hat + w_norm + extra
        return u, ControllerState(dx_c, dz, dx_hat, dw), diagnostics

    def _tracking_drive(self, state: ControllerState, xs: list[float], u: float, g: list[float],
                        e: list[float], x_c: list[float], x_d: list[float],
                        f_hat: list[float]) -> TrackingDrive:
        """Per-network signal multiplying θ_i in the weight update; see subclasses."""
        raise NotImplementedError

    def step(self, t: float, x: Sequence[float] | np.ndarray, y_r: float, dy_r: float,
             dt: float) -> tuple[float, dict[str, float]]:
        """One sample: u and diagnostics at t_k, then advance the states to t_k + dt (Euler).

        Parameters
        ----------
        t : float
            Sample time t_k [s] (the laws are time-invariant; kept for the record).
        x : sequence of float, length n
            Measured state x(t_k).
        y_r, dy_r : float
            y_r(t_k) and dy_r/dt(t_k).
        dt : float
            Sample period [s], 0 < dt <= :func:`max_sample_period`.

        Returns
        -------
        u : float
            Control to hold over [t_k, t_k + dt).
        diagnostics : dict
            Named values of t_k (:attr:`diagnostic_names`).
        """
        u, values = self.step_values(t, x, y_r, dy_r, dt)
        return u, dict(zip(self.diagnostic_names, values))

    def step_values(self, t: float, x: Sequence[float] | np.ndarray, y_r: float, dy_r: float,
                    dt: float) -> tuple[float, list[float]]:
        """As :meth:`step`, with the diagnostics as a list in :attr:`diagnostic_names` order."""
        if not 0.0 < dt <= self.max_dt:
            positive_scalar('dt', dt)
            raise ParameterError(
                f'dt: must be <= {MAX_DT_OVER_ALPHA} × min(alpha) = {self.max_dt} s for the '
                f'command filters (got {dt})')
        initialise = self.state is None
        if self.state is None:
            self.state = self.initial_state(x)
        state = self.state
        u, rate, diagnostics = self.rates(state, x, y_r, dy_r, initialise=initialise)
        n = self.order
        state.x_c = [state.x_c[i] + dt * rate.x_c[i] for i in range(n)]
        if self.composite:
            state.z = [state.z[i] + dt * rate.z[i] for i in range(n)]
            state.x_hat = [state.x_hat[i] + dt * rate.x_hat[i] for i in range(n)]
        state.w = state.w + dt * rate.w
        return u, diagnostics

    def hold(self, t: float, x: Sequence[float] | np.ndarray, y_r: float, dy_r: float,
             steps: int, dt: float) -> None:
        """Advance the states over ``steps`` samples of period ``dt`` with the sample
        (x, y_r, dy_r) of time ``t`` held (zero-order hold); the outputs are dropped.

        For samples that never came — in real time the plant publishes no state for the
        steps it skipped — exactly as if the held sample had been delivered for each."""
        for _ in range(steps):
            self.step_values(t, x, y_r, dy_r, dt)


class DscPe(DscController):
    """DSC-PE: composite update from compensated tracking and prediction errors."""

    kind = name = 'dsc_pe'
    composite = True

    def _tracking_drive(self, state: ControllerState, xs: list[float], u: float, g: list[float],
                        e: list[float], x_c: list[float], x_d: list[float],
                        f_hat: list[float]) -> TrackingDrive:
        n = self.order
        k, z = self._k, state.z
        dz = [0.0] * n
        for i in range(n):  # (12), (22), (31) / (48), (50)
            rate = -k[i] * z[i]
            if i > 0:
                rate -= g[i - 1] * z[i - 1]
            if i < n - 1:
                rate += g[i] * (z[i + 1] + x_c[i + 1] - x_d[i + 1])
            dz[i] = rate
        nu = [e[i] - z[i] for i in range(n)]  # (13), (23), (32)
        z_nn = [xs[i] - state.x_hat[i] for i in range(n)]
        inputs = xs[1:] + [u]
        dx_hat = [f_hat[i] + g[i] * inputs[i] + self._beta[i] * z_nn[i]  # (15), (25), (34)
                  for i in range(n)]                                     # / (49), (51)
        drive = np.array([nu[i] + self._gamma_z[i] * z_nn[i] for i in range(n)])
        return drive, dz, dx_hat, nu + list(z) + z_nn + list(state.x_hat)


class DscClassic(DscController):
    """DSC-CLASSIC: the same law, weights driven by the raw tracking errors e_i."""

    kind = name = 'dsc_classic'

    def _tracking_drive(self, state: ControllerState, xs: list[float], u: float, g: list[float],
                        e: list[float], x_c: list[float], x_d: list[float],
                        f_hat: list[float]) -> TrackingDrive:
        n = self.order
        return np.array(e), [0.0] * n, [0.0] * n, []


#: Controller classes by kind name.
CONTROLLER_KINDS: dict[str, type[DscController]] = {DscPe.kind: DscPe, DscClassic.kind: DscClassic}
