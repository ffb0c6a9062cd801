"""A controller with no neural network, as a cndsc plugin: dynamic surface control, f̂ = 0.

The law of DSC (Xu et al. 2014, (8)-(10), (18)-(20), (28)-(29)) for g_i = 1 with the network
estimates left out: first-order command filters α_{i+1} dx_{i+1}^c/dt + x_{i+1}^c = x_{i+1}^d,

    e_1 = x_1 - y_r,              x_2^d = -k_1 e_1 + dy_r/dt
    e_i = x_i - x_i^c,            x_{i+1}^d = -k_i e_i - e_{i-1} + dx_i^c/dt
    u = -k_n e_n - e_{n-1} + dx_n^c/dt

It knows nothing of f_i, so what f_i does is left to the gains. Run it with
``run_experiment.py --controller examples/surface_law.py:SurfaceLaw`` (or in-process with
``cndsc_core.registry.create('examples/surface_law.py:SurfaceLaw', order=3)``). It imports
nothing of cndsc: a plugin needs only this shape.
"""

import math


class SurfaceLaw:
    """Dynamic surface control without function estimates, for a strict-feedback plant with
    g_i = 1 (the paper's examples 1 and 2)."""

    name = 'surface_law'

    def __init__(self, order, k=(20.0,), alpha=(0.005,)):
        self.order = order
        self.k = list(k) * order if len(k) == 1 else list(k)
        self.alpha = list(alpha) * (order - 1) if len(alpha) == 1 else list(alpha)
        if len(self.k) != order or len(self.alpha) != order - 1:
            raise ValueError(f'k needs {order} values and alpha {order - 1} (or one each)')
        if min(self.k) <= 0 or min(self.alpha) <= 0:
            raise ValueError('k and alpha must be > 0')
        self.max_dt = 0.5 * min(self.alpha)  # explicit Euler on the filters
        self.x_c = None

    def step(self, t, x, y_r, dy_r, dt):
        """u and e_1..e_n at t_k; the filters advance to t_k + dt (explicit Euler)."""
        n = self.order
        initialise = self.x_c is None
        if initialise:
            self.x_c = [0.0] * n
        e = [0.0] * n
        rates = [0.0] * n
        filter_rate = dy_r
        for i in range(n):
            e[i] = x[i] - (y_r if i == 0 else self.x_c[i])
            command = -self.k[i] * e[i] + filter_rate - (e[i - 1] if i else 0.0)
            if i == n - 1:
                u = command
                break
            if initialise:
                self.x_c[i + 1] = command  # x_{i+1}^c(0) = x_{i+1}^d(0)
            filter_rate = (command - self.x_c[i + 1]) / self.alpha[i]
            rates[i + 1] = filter_rate
        self.x_c = [c + dt * r for c, r in zip(self.x_c, rates)]
        if not math.isfinite(u):
            raise ArithmeticError(f'u is {u} at t = {t}')
        return u, {f'e{i + 1}': value for i, value in enumerate(e)}
