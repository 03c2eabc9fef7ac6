"""Pictures of predicted motion (paper Fig. 4 to 6), error-versus-horizon and training curves.

Drawn with matplotlib from forward kinematics; no Keras here.
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib import animation  # noqa: E402
import numpy as np  # noqa: E402

from data_utils.kinematics import forward_kinematics  # noqa: E402

__all__ = ["plot_strip", "plot_gif", "plot_error_curves", "plot_training_curves", "plot_scored"]


def _bones(skeleton):
    """Parent-child pairs worth drawing (skip zero-length bones)."""
    offsets = skeleton.offsets_array()
    return [(p, j) for j, p in enumerate(skeleton.parents)
            if p >= 0 and np.linalg.norm(offsets[j]) > 1e-6]


def _side(skeleton, j):
    name = skeleton.joint_names[j].lower()
    return "left" if name.startswith("left") or name.startswith("l") and not name.startswith(
        "lower") else "right"


def _segments(pos, bones):
    """Each bone's ``(xs, ys, zs)`` in the plot's axes: x, z, then y up (H3.6M's
    y is up after the usual swap)."""
    return [([pos[p, 0], pos[j, 0]], [pos[p, 2], pos[j, 2]], [pos[p, 1], pos[j, 1]])
            for p, j in bones]


def _draw(ax, skeleton, pos, left, right):
    bones = _bones(skeleton)
    for (p, j), xyz in zip(bones, _segments(pos, bones)):
        ax.plot(*xyz, color=left if _side(skeleton, j) == "left" else right, lw=2)


def _setup(ax, center, radius=800):
    ax.set_xlim(center[0] - radius, center[0] + radius)
    ax.set_ylim(center[2] - radius, center[2] + radius)
    ax.set_zlim(center[1] - radius, center[1] + radius)
    ax.set_axis_off()
    ax.view_init(elev=10, azim=-70)


def _sequences(true_raw, pred_raw, skeleton):
    """``[(label, positions, colours)]``: the ground truth (when there is one) and the
    prediction, the rows of a strip and the panels of a GIF."""
    rows = [("prediction", forward_kinematics(pred_raw, skeleton), ("#9b59b6", "#2ecc71"))]
    if true_raw is not None and len(true_raw):
        rows.insert(0, ("ground truth", forward_kinematics(true_raw, skeleton),
                        ("#1f77b4", "#d62728")))
    return rows


def plot_strip(path, observed_raw, true_raw, pred_raw, skeleton, title="", every=3):
    """A PNG strip: last observed frames, then ground truth (top) and prediction
    (bottom); ``true_raw=None`` (a forecast past the end of a clip) draws the
    prediction row alone."""
    rows = _sequences(true_raw, pred_raw, skeleton)
    obs_pos = forward_kinematics(observed_raw[-4:], skeleton)
    frames = list(range(0, len(pred_raw), every))
    cols = len(obs_pos) + len(frames)
    fig = plt.figure(figsize=(2.0 * cols, 2.8 * len(rows)))
    center = obs_pos[-1, 0]
    for row, (label, seq, colors) in enumerate(rows):
        for c in range(cols):
            ax = fig.add_subplot(len(rows), cols, row * cols + c + 1, projection="3d")
            if c < len(obs_pos):
                _draw(ax, skeleton, obs_pos[c], "#7f7f7f", "#bfbfbf")
                ax.set_title(f"obs {c - len(obs_pos) + 1}", fontsize=7)
            elif frames[c - len(obs_pos)] < len(seq):
                k = frames[c - len(obs_pos)]
                _draw(ax, skeleton, seq[k], *colors)
                ax.set_title(f"{'truth' if label == 'ground truth' else 'pred'} +{(k + 1) * 40} ms",
                             fontsize=7)
            _setup(ax, center)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def plot_gif(path, observed_raw, true_raw, pred_raw, skeleton, title="", fps=12):
    """An animated GIF: observed frames, then ground truth beside the prediction
    (the prediction alone where ``true_raw`` is None)."""
    obs = forward_kinematics(observed_raw, skeleton)
    panels = _sequences(true_raw, pred_raw, skeleton)
    fig = plt.figure(figsize=(3 * len(panels), 3.2))
    center = obs[-1, 0]
    n_obs = obs.shape[0]
    bones = _bones(skeleton)
    is_left = [_side(skeleton, j) == "left" for _, j in bones]
    # The axes and one line per bone are made once; each frame moves the lines
    # (redrawing the axes per frame took ~0.5 s a frame).
    lines = []
    for i, (name, _, _) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), i + 1, projection="3d")
        ax.set_title(name, fontsize=8)
        _setup(ax, center)
        lines.append([ax.plot([0, 0], [0, 0], [0, 0], lw=2)[0] for _ in bones])
    suptitle = fig.suptitle("", fontsize=8)

    def show(panel_lines, pos, left, right):
        for line, xyz, on_left in zip(panel_lines, _segments(pos, bones), is_left):
            line.set_data_3d(*xyz)
            line.set_color(left if on_left else right)
            line.set_visible(True)

    def update(i):
        if i < n_obs:
            for panel_lines in lines:
                show(panel_lines, obs[i], "#7f7f7f", "#bfbfbf")
            label = f"observed frame {i + 1}/{n_obs}"
        else:
            k = i - n_obs
            for panel_lines, (_, seq, colors) in zip(lines, panels):
                if k < len(seq):
                    show(panel_lines, seq[k], *colors)
                else:
                    for line in panel_lines:
                        line.set_visible(False)
            label = f"+{(k + 1) * 40} ms"
        suptitle.set_text(f"{title}  {label}")
        return []

    anim = animation.FuncAnimation(fig, update, frames=n_obs + len(pred_raw))
    anim.save(path, writer=animation.PillowWriter(fps=fps))
    plt.close(fig)
    return path


def plot_error_curves(path, curves, title=""):
    """Error against horizon; ``curves`` = {label: (horizons_ms, values)}."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, (ms, values) in curves.items():
        pts = [(m, v) for m, v in zip(ms, values) if v is not None]
        if pts:
            ax.plot(*zip(*pts), marker="o", label=label,
                    ls="--" if "(paper" in label else "-")
    ax.set_xlabel("prediction horizon (ms)")
    ax.set_ylabel("Euler-angle error")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


_HORIZON_STYLES = ("-", "--", "-.", ":")


def _draw_loss(ax, label, metrics, smooth, color):
    """A run's training loss, a moving mean over ``smooth`` logged rows."""
    if not metrics:
        return
    steps = np.array([m["step"] for m in metrics])
    loss = np.array([m["loss"] for m in metrics], dtype=float)
    n = max(1, min(int(smooth), len(loss)))
    mean = np.convolve(loss, np.ones(n) / n, mode="valid")
    ax.plot(steps[n - 1:], mean, color=color, lw=1, label=label)


def _draw_history(ax, label, history, horizons_ms, color):
    """A run's periodic test error per horizon, and its held-out split's (train.py
    --validation) fainter, with square markers."""
    for j, ms in enumerate(horizons_ms):
        style = _HORIZON_STYLES[j % 4]
        pts = []
        for h in history:
            if ms not in h["horizons_ms"]:
                raise ValueError(f"plot_training_curves: {label}: the evaluation at step "
                                 f"{h.get('step')} has no {ms} ms horizon")
            value = h["average"]["mean"][h["horizons_ms"].index(ms)]
            if value is not None:
                pts.append((h["step"], value))
        if pts:
            ax.plot(*zip(*pts), color=color, marker="o", ms=3, ls=style,
                    label=f"{label}, {ms} ms")
        val = [(h["step"], h["validation"]["average"]["mean"][h["horizons_ms"].index(ms)],
                h["validation"].get("holdout")) for h in history
               if (h.get("validation") or {}).get("average", {}).get("mean")]
        if val:
            ax.plot([v[0] for v in val], [v[1] for v in val], color=color, marker="s", ms=3,
                    alpha=0.45, lw=1, ls=style,
                    label=f"{label}, validation ({val[-1][2]}), {ms} ms")


def _draw_point(ax, label, point, horizons_ms, marker):
    """One evaluated model ``(step, horizons_ms, errors)`` as black markers."""
    step, point_horizons, errors = point
    point_horizons = list(point_horizons)
    for j, ms in enumerate(horizons_ms):
        if ms not in point_horizons:
            raise ValueError(f"plot_training_curves: point {label!r} has no {ms} ms horizon "
                             f"(it has {point_horizons})")
        value = errors[point_horizons.index(ms)]
        if value is None:
            raise ValueError(f"plot_training_curves: point {label!r} has no error at {ms} ms")
        ax.plot([step], [value], color="black", marker=marker, ms=10, ls="none",
                label=f"{label} (each horizon)" if j == 0 else None)


def plot_training_curves(path, runs, horizons_ms=(80, 400, 1000), zero_velocity=None, title="",
                         smooth=10, points=None):
    """Training loss and periodic test error (and validation error, when the
    history has it) against the training step.

    ``runs`` = {label: (metrics, eval_history)}: the rows of a run's
    ``metrics.jsonl`` (``step``, ``loss``) and ``eval_history.jsonl`` (``step``,
    ``horizons_ms``, ``average``); the loss is a moving mean over ``smooth``
    logged rows. ``zero_velocity``: the baseline's average per horizon (same
    ``horizons_ms`` as the history), drawn as dotted lines. ``points`` =
    {label: (step, horizons_ms, errors)}: single evaluated models drawn as black
    markers (star, plus, cross, diamond) at ``step`` (e.g. the mean of a run's checkpoints, whose errors no
    single checkpoint of the history has).
    """
    if not runs:
        raise ValueError("plot_training_curves: no runs given")
    fig, (ax_loss, ax_err) = plt.subplots(1, 2, figsize=(11, 4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (label, (metrics, history)) in enumerate(runs.items()):
        color = colors[i % len(colors)]
        _draw_loss(ax_loss, label, metrics, smooth, color)
        _draw_history(ax_err, label, history, horizons_ms, color)
    for i, (label, point) in enumerate((points or {}).items()):
        _draw_point(ax_err, label, point, horizons_ms, ("*", "P", "X", "D")[i % 4])
    if zero_velocity is not None:
        reference = next((h for _, hs in runs.values() for h in hs), None)
        if reference is not None:
            for ms in horizons_ms:
                ax_err.axhline(zero_velocity[reference["horizons_ms"].index(ms)], color="gray",
                               lw=0.8, ls=":")
            ax_err.plot([], [], color="gray", ls=":", label="zero-velocity (each horizon)")
    ax_loss.set_xlabel("training step")
    ax_loss.set_ylabel(f"D-loss (moving mean of {smooth} logged steps)")
    ax_err.set_xlabel("training step")
    ax_err.set_ylabel("average Euler-angle error")
    for ax in (ax_loss, ax_err):
        ax.grid(alpha=0.3)
    ax_loss.legend(fontsize=7, loc="upper right")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    # The error legend hangs below the whole figure, after the layout, and the
    # saved image grows to hold it: inside the axes it hid the curves, and as
    # part of the layout it squashed the panels when several runs were compared.
    handles, labels = ax_err.get_legend_handles_labels()
    if labels:
        fig.legend(handles, labels, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, 0.0),
                   ncol=2, frameon=False)
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_scored(plot_dir, dataset, result, predictions, baselines, actions, windows, protocol):
    """What ``eval.py --plot_dir`` draws for a scored ``dataset``: a strip and a GIF of
    each of ``windows`` of each of ``actions`` (``predictions``: raw ``{action: [n,
    25, D]}``), and the error-versus-horizon plot of ``result`` beside ``baselines``
    and, on the test set, the paper's rows. Returns ``(written paths, warnings)``;
    a window index the action lacks is a ``ValueError``."""
    import os

    from data_utils import report
    os.makedirs(plot_dir, exist_ok=True)
    name = dataset.name
    split = "" if dataset.split == "test" else f"_{dataset.split}"
    written, warnings = [], []
    for action in actions:
        if action not in dataset.test:
            warnings.append(f"cannot plot {action}: not scored "
                            f"({dataset.skipped.get(action, 'not in this dataset')})")
            continue
        tw = dataset.test[action]
        for w in windows:
            if not 0 <= w < tw.observed.shape[0]:
                raise ValueError(f"--plot_windows: {action} has windows 0..{tw.observed.shape[0] - 1}")
            stem = os.path.join(plot_dir, f"{name}{split}_{action}_w{w}")
            title = f"{result['model']}: {action}, window {w}"
            args = (tw.observed_raw[w], tw.future_raw[w], predictions[action][w], dataset.skeleton,
                    title)
            written += [plot_strip(stem + ".png", *args), plot_gif(stem + ".gif", *args)]
    curves = {result["model"]: (result["horizons_ms"], result["average"].get("mean", []))}
    for b, r in baselines.items():
        curves[b] = (r["horizons_ms"], r["average"].get("mean", []))
    if not split:  # the paper's rows are test-set errors
        for model, (values, _) in report.published_rows(name, "average",
                                                        result["horizons_ms"]).items():
            curves[f"{model} (paper, all actions)"] = (result["horizons_ms"], values)
    title = f"{name}, protocol {protocol}, average over scored actions"
    if split:
        title += f", {dataset.split} ({dataset.validation_holdout} held out)"
    written.append(plot_error_curves(
        os.path.join(plot_dir, f"{name}{split}_error_vs_horizon_{protocol}.png"), curves, title))
    return written, warnings
