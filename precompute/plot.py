"""The paper's Fig. 1 for one tet: the fine body's homogenized stress against basis amplitude,
beside what the coarse element computes at the same deformation."""
import numpy as np

# Voigt slot -> label (the paper numbers the bases m = 1..6 as xx, yy, zz, xy, xz, yz).
BASIS_LABELS = ["xx (m=1)", "yy (m=2)", "zz (m=3)", "yz (m=6)", "xz (m=5)", "xy (m=4)"]


def plot_curves(result, tet, path):
    """Write a PNG of the 6 bases' stress-strain curves of coarse ``tet``, both signs.

    Solid: |S_hom|, the relaxed fine body's homogenized second Piola-Kirchhoff stress (signed
    by alpha); dashed: |C_T : E(F)|, the coarse StVK element's own stress at the same
    F = I + alpha H; dotted (right axis): their relative deviation, which must stay below the
    tolerance; shaded: the admissible alpha range (the whole axis where it is unbounded).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = result.curve_for(tet)
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5), constrained_layout=True)
    for slot, ax in enumerate(axes.ravel()):
        low, high = curves.alpha_lower[slot], curves.alpha_upper[slot]
        # Show a few times a bounded range: the whole grid up to |alpha| = 1 would squeeze it to a line.
        reach = min(1.0, 6.0 * max(-low, high))
        low, high = max(low, -reach), min(high, reach)
        for side, colour in ((0, "tab:blue"), (1, "tab:red")):
            alpha = curves.alpha[slot, side]
            shown = np.abs(alpha) <= reach
            sign = np.sign(alpha[shown])
            ax.plot(alpha[shown], sign * curves.stress[slot, side, shown], "o-", ms=3, color=colour,
                    label="fine body, homogenized S" if side == 0 else None)
            ax.plot(alpha[shown], sign * curves.coarse[slot, side, shown], "--", color="k",
                    label="coarse element, C : E" if side == 0 else None)
        twin = ax.twinx()  # the criterion itself: relative deviation from the linear prediction
        for side in (0, 1):
            alpha = curves.alpha[slot, side]
            shown = np.abs(alpha) <= reach
            twin.plot(alpha[shown], curves.error[slot, side, shown] / curves.coarse[slot, side, shown],
                      ":", color="0.45", lw=1)
        twin.axhline(result.linear_tol, color="0.45", lw=0.8)
        twin.set_ylim(0.0, 4.0 * result.linear_tol)
        twin.set_ylabel("relative deviation (dotted; line: tolerance)", color="0.45", fontsize=8)
        ax.axvspan(low, high, color="tab:green", alpha=0.15,
                   label=f"admissible: E in [{curves.strain_lower[slot]:.4g}, {curves.strain_upper[slot]:.4g}]")
        ax.set_xlim(-1.05 * reach, 1.05 * reach)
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
