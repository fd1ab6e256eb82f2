"""The paper's Fig. 1 for one tet: homogenized stress against basis amplitude, with the linear fit."""
import numpy as np

# Voigt slot -> label (the paper numbers the bases m = 1..6 as xx, yy, zz, xy, xz, yz).
BASIS_LABELS = ["xx (m=1)", "yy (m=2)", "zz (m=3)", "yz (m=6)", "xz (m=5)", "xy (m=4)"]


def plot_curves(result, tet, path):
    """Write a PNG of the 6 bases' stress-strain curves of coarse ``tet``, both signs.

    Solid: |volume-averaged P| of the relaxed nonlinear sub-problem (signed by alpha);
    dashed: the linear prediction |alpha C e_k|; dotted (right axis): their relative deviation,
    which must stay below the tolerance; shaded: the admissible alpha range.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = result.curve_for(tet)
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5), constrained_layout=True)
    for slot, ax in enumerate(axes.ravel()):
        low, high = curves.alpha_lower[slot], curves.alpha_upper[slot]
        # Show a few times the admissible range: the whole grid up to |alpha| = 1 would squeeze it to a line.
        reach = min(1.0, 6.0 * max(-low, high))
        for side, colour in ((0, "tab:blue"), (1, "tab:red")):
            alpha = curves.alpha[slot, side]
            shown = np.abs(alpha) <= reach
            sign = np.sign(alpha[shown])
            ax.plot(alpha[shown], sign * curves.stress[slot, side, shown], "o-", ms=3, color=colour,
                    label="homogenized" if side == 0 else None)
            ax.plot(alpha[shown], sign * curves.linear[slot, side, shown], "--", color="k",
                    label="linear prediction" if side == 0 else None)
        twin = ax.twinx()  # the criterion itself: relative deviation from the linear prediction
        for side in (0, 1):
            alpha = curves.alpha[slot, side]
            shown = np.abs(alpha) <= reach
            twin.plot(alpha[shown], curves.error[slot, side, shown] / curves.linear[slot, side, shown],
                      ":", color="0.45", lw=1)
        twin.axhline(result.linear_tol, color="0.45", lw=0.8)
        twin.set_ylim(0.0, 4.0 * result.linear_tol)
        twin.set_ylabel("relative deviation (dotted; line: tolerance)", color="0.45", fontsize=8)
        ax.axvspan(low, high, color="tab:green", alpha=0.15,
                   label=f"admissible: E in [{curves.strain_lower[slot]:.4g}, {curves.strain_upper[slot]:.4g}]")
        ax.axhline(0.0, color="0.7", lw=0.5)
        ax.axvline(0.0, color="0.7", lw=0.5)
        ax.set_title(f"basis {BASIS_LABELS[slot]}")
        ax.set_xlabel("alpha")
        ax.set_ylabel("stress magnitude (Pa), signed by alpha")
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(f"tet {tet} (level-selection tolerance {result.linear_tol:g}, "
                 f"sub-problem {int(result.tet_problem[tet])})")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
