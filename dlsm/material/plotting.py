"""Data against fitted curves, as in the paper's Figs. 2-3 (q and eps_vol against eps_axial)."""

from __future__ import annotations

import numpy as np

from dlsm.errors import InputError
from dlsm.material.calibration import FitResult, model_eps_vol, model_q
from dlsm.material.driver import predict_curves
from dlsm.material.duncan_chang import DCSettings
from dlsm.material.triaxial_data import TriaxialTest


def plot_fit(tests: list[TriaxialTest], res: FitResult, path: str) -> None:
    """Two panels: q (kPa) and eps_vol (%, contraction positive) against eps_axial (%); markers are
    data, solid lines the fitted model (closed form up to the peak strain), dashed lines the modified
    model (Eq. 10, with the simulation caps) from the material-point driver; one colour per sigma3."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    cmap = plt.get_cmap("viridis")
    for k, (t, tf) in enumerate(zip(tests, res.tests)):
        col = cmap(k / max(len(tests) - 1, 1))
        ax1.plot(100 * t.eps_axial, t.q_kpa, "o", ms=3, color=col, label=f"{t.sigma3_kpa:g} kPa")
        ax2.plot(100 * t.eps_axial, 100 * t.eps_vol, "o", ms=3, color=col)
        e = np.linspace(0, t.eps_axial[tf.n_used - 1], 200)
        ax1.plot(100 * e, model_q(res.params, t.sigma3_kpa, e, tf.eps0), "-", color=col)
        ax2.plot(100 * e, 100 * model_eps_vol(res.params, t.sigma3_kpa, e, tf.eps0), "-", color=col)
        c = predict_curves(res.params, t.sigma3_kpa, eps_max=float(t.eps_axial[-1]), n_steps=200,
                           settings=DCSettings(modified=True))
        ax2.plot(100 * (c.eps_axial + tf.eps0), 100 * (c.eps_vol + tf.eps0), "--", color=col, lw=1)
    ax1.set_xlabel("axial strain (%)")
    ax1.set_ylabel("q = sigma1 - sigma3 (kPa)")
    ax2.set_xlabel("axial strain (%)")
    ax2.set_ylabel("volumetric strain (%, contraction +)")
    ax1.legend(title="sigma3", fontsize=8)
    ax1.set_title("data (o), fitted DC model (-)")
    ax2.set_title("data (o), original (-), modified Eq. 10 (--)")
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=120)
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot write plot ({exc})", path=path) from None
    finally:
        plt.close(fig)
