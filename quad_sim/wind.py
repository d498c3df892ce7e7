"""Wind: a constant mean wind plus optional seeded, deterministic gusts (pure core,
no ROS).

Gust model
----------
Each NED axis k carries a sum of sinusoids whose amplitudes follow the spectrum
of a first-order Gauss-Markov process (the temporal form of the Dryden
longitudinal spectrum for frozen turbulence advected past the vehicle):

    S_k(w) = (2 sigma_k^2 T_k / pi) / (1 + (w T_k)^2)      one-sided, w in rad/s,

so integral_0^inf S_k dw = sigma_k^2 and the correlation time is T_k. Mode
frequencies are log-spaced over [0.05 / T_k, 20 / T_k] (one random frequency in
each log bin), amplitudes a_i = sqrt(2 S(w_i) dw_i) rescaled so that
sum a_i^2 / 2 = sigma_k^2 exactly (the long-run variance), phases uniform. All
random numbers come from numpy's default_rng(seed), so a gust history is a pure,
smooth function of time: the same seed gives the same gusts bit for bit, and an
RK4 integrator can evaluate it at its stage times. The field does not depend on
position (the vehicle is small against the turbulence length scale).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GustConfig:
    """Seeded gust parameters.

    sigma_ned_mps: (3,) standard deviation of the gust velocity per NED axis [m/s].
    correlation_time_s: (3,) correlation time T per axis [s] (Dryden L / V).
    n_modes: sinusoids per axis (>= 1).
    seed: random seed for frequencies and phases.
    """
    sigma_ned_mps: tuple = (1.0, 1.0, 0.5)
    correlation_time_s: tuple = (2.0, 2.0, 1.0)
    n_modes: int = 12
    seed: int = 0

    def __post_init__(self):
        for name in ('sigma_ned_mps', 'correlation_time_s'):
            v = getattr(self, name)
            try:
                a = tuple(float(x) for x in v)
            except (TypeError, ValueError):
                raise ValueError(f'GustConfig.{name} must be 3 numbers, got {v!r}') from None
            if len(a) != 3 or not all(math.isfinite(x) for x in a):
                raise ValueError(f'GustConfig.{name} must have shape (3,) and be finite, got {v!r}')
            object.__setattr__(self, name, a)
        if any(s < 0 for s in self.sigma_ned_mps):
            raise ValueError('GustConfig.sigma_ned_mps must be >= 0')
        if any(t <= 0 for t in self.correlation_time_s):
            raise ValueError('GustConfig.correlation_time_s must be > 0')
        if isinstance(self.n_modes, bool) or not isinstance(self.n_modes, int) or self.n_modes < 1:
            raise ValueError(f'GustConfig.n_modes must be an int >= 1, got {self.n_modes!r}')
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f'GustConfig.seed must be an int, got {self.seed!r}')


class GustField:
    """Deterministic gust velocity in NED as a function of time (see module doc)."""

    def __init__(self, config: GustConfig):
        self.config = config
        rng = np.random.default_rng(config.seed)
        n = config.n_modes
        amps, freqs, phases = [], [], []
        for sigma, T in zip(config.sigma_ned_mps, config.correlation_time_s):
            edges = np.geomspace(0.05 / T, 20.0 / T, n + 1)
            w = edges[:-1] * (edges[1:] / edges[:-1]) ** rng.uniform(0.0, 1.0, n)
            S = (2.0 * sigma ** 2 * T / math.pi) / (1.0 + (w * T) ** 2)
            a = np.sqrt(2.0 * S * np.diff(edges))
            var = float(np.sum(a * a) / 2.0)
            a = a * (sigma / math.sqrt(var)) if var > 0.0 else a
            amps.append(a)
            freqs.append(w)
            phases.append(rng.uniform(0.0, 2.0 * math.pi, n))
        #: (3, n) amplitudes [m/s], angular frequencies [rad/s], phases [rad].
        self.amplitude_mps = np.array(amps)
        self.omega_radps = np.array(freqs)
        self.phase_rad = np.array(phases)
        # Flat Python lists for the scalar evaluation (math.sin is faster than numpy
        # for a few dozen terms).
        self._modes = [list(zip(a.tolist(), w.tolist(), p.tolist()))
                       for a, w, p in zip(amps, freqs, phases)]

    def __call__(self, t_s: float) -> tuple[float, float, float]:
        """Gust velocity (north, east, down) [m/s] at time t_s [s]."""
        sin = math.sin
        return tuple(sum([a * sin(w * t_s + p) for a, w, p in axis]) for axis in self._modes)

    def sample(self, t_s) -> np.ndarray:
        """Vectorised: gust velocities at times t_s (shape (T,)) -> (T, 3) [m/s]."""
        t = np.asarray(t_s, dtype=float).reshape(-1)
        arg = self.omega_radps[None, :, :] * t[:, None, None] + self.phase_rad[None, :, :]
        return np.sum(self.amplitude_mps[None, :, :] * np.sin(arg), axis=2)
