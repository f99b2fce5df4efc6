"""The paper's test-set MSE figures (mean, SEM over 10 repeats), for comparison tables.

Holds :data:`PAPER_MSE`: task → architecture → {"return", "reward"} → (mean, SEM). Source: the
result files of the paper's original repository and Table A6 of Early et al. 2022
(appendix D.3); this module was generated from a collection of those figures. Lunar Lander
figures are label-scaled (÷100), its reward MSE in units of 1e-5.
"""

from __future__ import annotations

__all__ = ["PAPER_MSE"]

PAPER_MSE: dict[str, dict[str, dict[str, tuple[float, float]]]] = {
    "timer": {
        "isnn": {"return": (130.752, 1.53), "reward": (0.217, 0.001)},
        "emb": {"return": (3.151, 0.662), "reward": (101.822, 60.351)},
        "ins": {"return": (7.313, 2.627), "reward": (0.263, 0.038)},
        "csc": {"return": (0.605, 0.166), "reward": (0.073, 0.016)},
    },
    "moving": {
        "isnn": {"return": (22.238, 0.441), "reward": (0.068, 0.0)},
        "emb": {"return": (13.043, 0.899), "reward": (3.033, 0.715)},
        "ins": {"return": (11.13, 1.169), "reward": (0.069, 0.005)},
        "csc": {"return": (5.307, 0.299), "reward": (0.026, 0.002)},
    },
    "key": {
        "isnn": {"return": (7.764, 0.232), "reward": (0.011, 0.0)},
        "emb": {"return": (0.36, 0.055), "reward": (0.01, 0.008)},
        "ins": {"return": (0.488, 0.062), "reward": (0.002, 0.0)},
        "csc": {"return": (0.391, 0.083), "reward": (0.001, 0.0)},
    },
    "charger": {
        "isnn": {"return": (7.783, 0.214), "reward": (0.025, 0.0)},
        "emb": {"return": (0.689, 0.124), "reward": (0.037, 0.016)},
        "ins": {"return": (0.628, 0.126), "reward": (0.005, 0.001)},
        "csc": {"return": (0.125, 0.012), "reward": (0.001, 0.0)},
    },
    "lunar_lander": {
        "isnn": {"return": (2.3148, 0.051), "reward": (20.893, 9.337)},
        "emb": {"return": (0.6668, 0.2066), "reward": (434.724, 142.97)},
        "ins": {"return": (1.4652, 0.2942), "reward": (56.192, 33.937)},
        "csc": {"return": (1.2722, 0.2914), "reward": (23.617, 5.934)},
    },
    "toggle_switch": {
        "isnn": {"return": (0.03, 0.029), "reward": (0.002, 0.002)},
        "emb": {"return": (0.008, 0.002), "reward": (0.003, 0.001)},
        "ins": {"return": (0.062, 0.058), "reward": (0.004, 0.004)},
        "csc": {"return": (0.0, 0.0), "reward": (0.0, 0.0)},
    },
    "push_switch": {
        "isnn": {"return": (3.337, 0.054), "reward": (0.086, 0.001)},
        "emb": {"return": (0.663, 0.194), "reward": (0.206, 0.1)},
        "ins": {"return": (0.262, 0.154), "reward": (0.021, 0.008)},
        "csc": {"return": (0.14, 0.065), "reward": (0.012, 0.004)},
    },
    "dial": {
        "isnn": {"return": (5.489, 0.157), "reward": (0.954, 0.011)},
        "emb": {"return": (0.434, 0.075), "reward": (0.244, 0.077)},
        "ins": {"return": (0.111, 0.014), "reward": (0.026, 0.004)},
        "csc": {"return": (0.121, 0.043), "reward": (0.022, 0.007)},
    },
}
