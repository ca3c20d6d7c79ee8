"""Figures of Illustration III (sensor fusion). Every function returns a ``matplotlib.figure.Figure``;
the caller saves it or sends it to TensorBoard."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

COLOURS = {"mean": "tab:red", "settling": "tab:green", "static": "tab:red", "reference": "0.3",
           "gt": "tab:green", "hard": "tab:purple", "soft": "tab:gray"}
ILLUSTRATION = "illustration, not a measurement"


# --- Illustration III: sensor fusion -----------------------------------------------------------------

def sensor_fusion(run: dict, metrics: dict, background: dict, sigma: float) -> plt.Figure:
    """(a) the energy field along z1 -> z2 with the mean and the settling trajectory; (b) the trajectory
    over steps; (c) the bifurcation diagram of the sweep against the brentq branch and Delta_c."""
    fig, (ax_e, ax_t, ax_b) = plt.subplots(1, 3, figsize=(15, 4.2), gridspec_kw={"width_ratios": [1.2, 0.8, 1.3]})
    x, field = np.asarray(run["x"]), np.asarray(run["energy_field"])
    traj = np.asarray(run["trajectory"])
    e_traj = np.asarray(run["trajectory_energy"])
    ax_e.plot(x, field, "k-", lw=1.2, label="consistency energy E(s)")
    for z, name in zip(run["z_offsets"], ("z1", "z2")):
        ax_e.axvline(z, color="0.6", ls=":", lw=1)
        ax_e.text(z, field.min(), f" {name}", va="bottom", fontsize=8, color="0.4")
    ax_e.plot([0.0], [run["energy_mean"]], "o", color=COLOURS["mean"], ms=8, label="mean aggregate (z1 + z2)/2")
    ax_e.plot(traj, e_traj, ".-", color=COLOURS["settling"], ms=4, lw=0.8, label="settling trajectory")
    ax_e.plot([traj[-1]], [e_traj[-1]], "*", color=COLOURS["settling"], ms=13, label="settled state")
    ax_e.set_xlabel("offset from the mean along z1 -> z2")
    ax_e.set_ylabel("E")
    ax_e.set_title(f"Energy field, separation {run['separation']:.2f} = {run['separation'] / sigma:.2f} sigma", fontsize=10)
    ax_e.legend(fontsize=7, loc="upper center")

    ax_t.plot(np.arange(len(traj)), traj, "-", color=COLOURS["settling"], label="settling offset")
    ax_t.axhline(0.0, color=COLOURS["mean"], ls="--", lw=1, label="mean aggregate")
    for z in run["z_offsets"]:
        ax_t.axhline(z, color="0.6", ls=":", lw=1)
    ax_t.set_xlabel("settling step k")
    ax_t.set_ylabel("offset from the mean")
    ax_t.set_title("Trajectory (one-time tie-break at k = 0)", fontsize=10)
    ax_t.legend(fontsize=7)

    sw, crit = metrics["sweep"], metrics["critical"]
    sep, off, ref = (np.asarray(sw[k]) for k in ("separation", "signed_offset", "reference_amplitude"))
    bg = background["energy"]
    ax_b.contour(background["separation"], background["x"], bg.T, levels=np.linspace(0.05, 2.0, 12), colors="0.75",
                 linewidths=0.6)
    dc = crit["closed_form"]
    ax_b.plot(sep[sep <= dc], 0 * sep[sep <= dc], "-", color=COLOURS["mean"], lw=1.5, label="mean: stable")
    ax_b.plot(sep[sep >= dc], 0 * sep[sep >= dc], "--", color=COLOURS["mean"], lw=1.5, label="mean: local maximum")
    ax_b.plot(sep, ref, "-", color=COLOURS["reference"], lw=1, label="brentq branch +/-")
    ax_b.plot(sep, -ref, "-", color=COLOURS["reference"], lw=1)
    ax_b.plot(sep, off, ".", color=COLOURS["settling"], ms=3.5, label="settled (sweep)")
    ax_b.axvline(dc, color="tab:blue", ls=":", lw=1.2, label=f"closed form {dc:.3f}")
    if crit["measured"] is not None:
        ax_b.axvline(crit["measured"], color="tab:orange", ls="-", lw=0.8, label=f"measured {crit['measured']:.4f}")
    ax_b.set_xlabel("separation |z1 - z2|")
    ax_b.set_ylabel("settled offset from the mean (grey: contours of E - min E)")
    exp = metrics["branch_fit"]["exponent"]
    ax_b.set_title("Bifurcation diagram" + ("" if exp is None else f" (onset exponent {exp:.3f})"), fontsize=10)
    ax_b.legend(fontsize=7, loc="upper left")
    ax_b.set_xlim(sep[0], sep[-1])
    ax_b.set_ylim(background["x"][0], background["x"][-1])
    fig.tight_layout()
    return fig


# --- Illustration II: semantic ambiguity --------------------------------------------------------------
