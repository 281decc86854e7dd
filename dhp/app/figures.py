"""The paper's figures regenerated from our runs (PNG, written atomically)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dhp.evaluate.observer import described  # noqa: E402
from dhp.learn.antecedents import RHO_CENTRES, V_CENTRES  # noqa: E402


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        Path(tmp).unlink(missing_ok=True)
    return path


def training_lateral_error(histories: dict[str, np.ndarray], dt: float, path: Path) -> Path:
    """Lateral error against simulated training time (paper Figs 3-4), one panel per cost.

    ``histories[cost]`` is ``y_e`` of shape (steps, cars); the time axis is the total
    simulated driving of all cars, comparable with the paper's sequential driving.
    """
    fig, axes = plt.subplots(len(histories), 1, figsize=(9, 3.2 * len(histories)), squeeze=False,
                             layout="constrained")
    for ax, (name, y) in zip(axes[:, 0], histories.items()):
        steps, cars = y.shape
        t = np.arange(steps) * dt * cars
        for i in range(cars):
            ax.plot(t, y[:, i], lw=0.5, alpha=0.7)
        for level in (-1.0, 1.0):
            ax.axhline(level, color="k", ls="--", lw=0.8)
        ax.axhline(0.5, color="grey", ls=":", lw=0.8)
        ax.axhline(-0.5, color="grey", ls=":", lw=0.8)
        ax.set_ylim(-1.7, 1.7)
        ax.set_ylabel("y_e (m)")
        ax.set_title(f"{name}: lateral error during DHP training ({cars} cars in parallel)")
    axes[-1, 0].set_xlabel("simulated training time, all cars (s)")
    return _save(fig, path)


def kpsi_by_velocity(gains: dict[str, np.ndarray], path: Path) -> Path:
    """Learned heading gain ``Kpsi`` per rule against its velocity centre (paper Fig 5)."""
    fig, axes = plt.subplots(1, len(gains), figsize=(5 * len(gains), 3.6), squeeze=False, sharey=True)
    for ax, (name, g) in zip(axes[0], gains.items()):
        kpsi = np.asarray(g)[:, 2].reshape(len(V_CENTRES), len(RHO_CENTRES))  # rows: v, cols: rho
        for j, rho in enumerate(RHO_CENTRES):
            ax.plot(V_CENTRES, kpsi[:, j], "o-", label=f"rho_hat {rho:+.1f}")
        ax.set_xlabel("rule velocity centre (m/s)")
        ax.set_title(f"{name}: Kpsi per rule")
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("Kpsi (rad/rad)")
    axes[0, -1].legend(fontsize=7)
    return _save(fig, path)


def rule_visitation(visitation: dict[str, np.ndarray], path: Path) -> Path:
    """How much of training each rule saw: its firing strength summed over every car and step
    (s of full firing), steering and speed rules, one row per cost, on the rule grid."""
    fig, axes = plt.subplots(len(visitation), 2, figsize=(10, 3.6 * len(visitation)), squeeze=False,
                             layout="constrained")
    for row, (name, seconds) in zip(axes, visitation.items()):
        extent = [RHO_CENTRES[0] - 0.05, RHO_CENTRES[-1] + 0.05, V_CENTRES[0] - 2.5, V_CENTRES[-1] + 2.5]
        parts = ((row[0], 0, "steering rules (fire on rho_hat)"), (row[1], 1, "speed rules (rho_ahead)"))
        sep = "\n" if len(name) > 12 else " "  # a long name (a mean's training: stages.training_name) on its own line
        for ax, part, title in parts:
            grid = np.asarray(seconds)[part].reshape(len(V_CENTRES), len(RHO_CENTRES))
            im = ax.imshow(grid, origin="lower", cmap="viridis", aspect="auto", extent=extent)
            for (iv, ir), value in np.ndenumerate(grid):
                ax.text(RHO_CENTRES[ir], V_CENTRES[iv], f"{value:.0f}", ha="center", va="center", fontsize=8,
                        color="white" if value < 0.5 * grid.max() else "black")
            ax.set_title(f"{name}:{sep}{title}")
            ax.set_xlabel("rule rho_hat centre (rad/s)")
            ax.set_ylabel("rule velocity centre (m/s)")
            fig.colorbar(im, ax=ax, label="s of full firing")
    return _save(fig, path)


def evaluation_coverage(roads, training, path: Path) -> Path:
    """The (rho_hat, v) pairs the evaluation roads ask (every turn; its sharpest filled) beside the
    training curves' and the rule centres: how evenly the set covers the envelope."""
    from tasks.generator import sharpest_turn, turns_of

    fig, ax = plt.subplots(figsize=(7.5, 4.8), layout="constrained")
    rr, vv = np.meshgrid(RHO_CENTRES, V_CENTRES)
    ax.scatter(rr, vv, marker="+", s=120, color="0.6", label="rule centres")
    turns = np.array([t for r in roads for t in turns_of(r)])
    ax.scatter(np.abs(turns[:, 0]), turns[:, 1], s=12, color="tab:blue", alpha=0.35, label="evaluation: every turn")
    sharp = np.array([sharpest_turn(r) for r in roads])
    ax.scatter(sharp[:, 0], sharp[:, 1], s=30, color="tab:blue", label="evaluation: sharpest turn")
    paper = np.array([sharpest_turn(r) for r in training])
    ax.scatter(paper[:, 0], paper[:, 1], s=70, marker="s", facecolors="none", edgecolors="tab:red",
               label="the paper's ten training curves")
    v = np.linspace(15, 45, 100)
    for a in (4.5, 8.0):
        ax.plot(a / v, v, "k:" if a == 4.5 else "k--", lw=0.8, label=f"asks {a} m/s^2")
    ax.set_xlim(-0.01, 0.32)
    ax.set_ylim(17, 43)
    ax.set_xlabel("|rho_hat| asked at nominal speed (rad/s)")
    ax.set_ylabel("nominal speed (m/s)")
    ax.set_title(f"evaluation set: {len(roads)} generated roads over the paper's envelope")
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def lateral_acceleration(traces: dict[str, dict[str, object]], path: Path) -> Path:
    """Lateral acceleration (1 s mean) on curves, one line per cost (paper Figs 6-7).

    ``traces[curve][cost]`` is a :class:`dhp.evaluate.rollout.Trace`.
    """
    from tasks.criteria import moving_average

    fig, axes = plt.subplots(len(traces), 2, figsize=(11, 3.2 * len(traces)), squeeze=False, layout="constrained")
    for row, (curve, by_cost) in zip(axes, traces.items()):
        for name, tr in by_cost.items():
            dt = tr.time[1] - tr.time[0]
            window = int(round(1.0 / dt))
            if len(tr.time) >= window:  # a drive that crashed within its first second has no 1 s mean
                avg = np.abs(moving_average(tr.lateral_acceleration, window))  # as tasks.criteria.sustained_lat_acc
                row[0].plot(tr.time[window - 1:], avg, label=name)
            else:
                row[0].plot([], [], label=f"{name} (crashed within 1 s)")
            row[1].plot(tr.time, tr.state[:, 1], label=name)
        row[0].axhline(4.5, color="k", ls="--", lw=0.8, label="4.5: the paper's limit")
        row[0].axhline(4.7, color="k", ls=":", lw=0.8, label="4.7: with the tolerance")
        row[0].set_ylabel("|1 s mean a_y| (m/s^2)")
        row[0].set_title(f"{curve}: sustained lateral acceleration")
        row[1].set_ylabel("v (m/s)")
        row[1].set_title(f"{curve}: speed")
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 1].set_xlabel("time (s)")
    labelled = {}  # one legend above the panels (inside one it covered the curves), every row's lines once
    for ax in axes[:, 0]:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            labelled.setdefault(label, handle)
    fig.legend(labelled.values(), labelled.keys(), loc="outside upper center", ncol=len(labelled), fontsize=8)
    return _save(fig, path)


def cornering_sweep(points, front, rear, path: Path) -> Path:
    """Lateral acceleration against front and rear axle slip angle, per speed, with the
    configured curve (at static load) for reference. ``points``: ``tasks.plant_check.cornering_sweep``."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, wheels, tyre, name in ((axes[0], [0, 1], front, "front"), (axes[1], [2, 3], rear, "rear")):
        for v in sorted({p.speed for p in points}):
            pts = [p for p in points if p.speed == v]
            alpha = [np.mean(p.alpha[wheels]) for p in pts]
            ax.plot(alpha, [p.lat_acc for p in pts], "o-", label=f"MuJoCo {v:.0f} m/s")
        x = np.linspace(0, 0.25, 200)
        # The tyres' nominal load is the corner's static load, so an axle carries 2 Fz0 / g of the
        # car's mass: a_y = 2 F(alpha) / (2 Fz0 / g).
        ax.plot(x, tyre.lateral(x, tyre.peak(tyre.nominal_load)) * 9.81 / tyre.nominal_load, "k--",
                label="configured MF, static load")
        ax.set_xlabel(f"{name} slip angle (rad, axle mean)")
        ax.set_title(f"{name} axle")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("lateral acceleration (m/s^2)")
    axes[1].legend(fontsize=8)
    return _save(fig, path)


MODEL_COLOURS = {"compliant": "C2", "servo": "C1", "command": "C0"}  # one colour per steering model, both panels


def steering_servo(example: dict, path: Path) -> Path:
    """The steering path against the car (``surrogate.json``'s ``report.steering.example``): the
    command, MuJoCo's wheel angle and the identified servo's on a fitting record; MuJoCo's yaw rate
    and each steering model's open-loop prediction on a held-out record."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.6), layout="constrained")
    t = np.asarray(example["time"])
    a.step(t, example["command"], where="pre", color="0.6", label="command (held over each period)")
    a.plot(t, example["measured"], "k-", lw=2, label="MuJoCo wheel angle (end of period)")
    a.plot(t, example["servo"], f"{MODEL_COLOURS['servo']}--", label="identified servo (slew, lag)")
    if "compliant" in example:  # runs from before the compliance was identified lack it
        a.plot(t, example["compliant"], f"{MODEL_COLOURS['compliant']}:", lw=2,
               label="servo + compliance (on MuJoCo's states)")
    a.set_xlabel("time (s)")
    a.set_ylabel("steering angle (rad)")
    a.set_title(f"steering path, {example['record']}")
    a.legend(fontsize=8)
    th = np.asarray(example["held_out_time"])
    b.plot(th, example["yaw_rate_mujoco"], "k-", lw=2, label="MuJoCo")
    for name, rho in example["yaw_rate"].items():
        b.plot(th, rho, f"{MODEL_COLOURS.get(name, 'C3')}--", label=f"surrogate, steering: {name}")
    b.set_xlabel("time (s)")
    b.set_ylabel("yaw rate (rad/s)")
    b.set_title(f"open-loop prediction, held-out {example['held_out']}")
    b.legend(fontsize=8)
    for ax in (a, b):
        ax.grid(alpha=0.3)
    return _save(fig, path)


def sweep_by_delay(modes: dict[str, list[dict]], path: Path, observer: float | None = None) -> Path:
    """The robustness sweep's pass rate per steering-delay bin, one bar per mode (frozen, adapting,
    the references, the re-identified cases: ``dhp.evaluate.sweep.by_steering_delay`` rows each), its
    count on top (passed / cases where a mode's bin holds fewer cases than the first mode's); the title
    says so where every drive went through a state observer of gain ``observer``."""
    names = list(modes)
    bins = modes[names[0]]
    per_bin = max(1.3, 1.4 * len(names) / 3)  # inches: room for the bars, and for the two-line tick labels
    fig, ax = plt.subplots(figsize=(2.2 + per_bin * len(bins), 3.6), layout="constrained")
    width = 0.8 / len(names)
    x = np.arange(len(bins))
    for j, name in enumerate(names):
        rows = modes[name]
        rate = [100.0 * b["passed"] / b["cases"] if b["cases"] else 0.0 for b in rows]
        passed, cases = sum(b["passed"] for b in rows), sum(b["cases"] for b in rows)
        bars = ax.bar(x + (j - (len(names) - 1) / 2) * width, rate, width * 0.95, label=f"{name}: {passed} / {cases}")
        for bar, b, whole in zip(bars, rows, bins):
            if not b["cases"]:  # none of this mode's cases in the bin (the re-identified subset): no bar, no count
                continue
            count = str(b["passed"]) if b["cases"] == whole["cases"] else f"{b['passed']}/{b['cases']}"
            ax.text(bar.get_x() + bar.get_width() / 2, bar.get_height() + 1, count, ha="center", va="bottom",
                    fontsize=7)
    ax.set_xticks(x, [f"{b['steer_delay_ms'][0]:.0f}-{b['steer_delay_ms'][1]:.0f} ms\n({b['cases']} cases)"
                      for b in bins])
    ax.axhline(90.0, color="k", ls=":", lw=0.8)
    ax.set_ylim(0, 112)
    ax.set_ylabel("cases passed (%): within 1 m, no crash")
    ax.set_xlabel("steering delay")
    through = "" if observer is None else f"\n{described(observer)}"
    ax.set_title(f"Robustness sweep by steering delay (dotted: 90 %){through}")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), title="passed, all delays", title_fontsize=8)
    return _save(fig, path)


def drive_response(responses: list[dict], model: str, path: Path) -> Path:
    """The speed's gain from a slip step, period by period (``surrogate.json``'s
    ``report.drive.step_response``): MuJoCo's against the surrogate's, one panel per speed. A
    first period short of the next ones is the drive acting late within a period."""
    fig, axes = plt.subplots(1, len(responses), figsize=(4.2 * len(responses), 3.2), layout="constrained",
                             squeeze=False)
    for ax, r in zip(axes[0], responses):
        k = np.arange(1, len(r["mujoco"]) + 1)
        ax.bar(k - 0.2, r["mujoco"], width=0.4, color="k", label="MuJoCo")
        ax.bar(k + 0.2, r["surrogate"], width=0.4, color="C0", label=f"surrogate (drive: {model})")
        ax.set_xlabel("control period after the step")
        ax.set_title(f"slip step at {r['speed']:.0f} m/s")
        low = 0.8 * min(min(r["mujoco"]), min(r["surrogate"]))
        ax.set_ylim(low, 1.05 * max(max(r["mujoco"]), max(r["surrogate"])))
        ax.grid(alpha=0.3, axis="y")
    axes[0, 0].set_ylabel("speed gain per period, (m/s) per unit slip")  # the same quantity in every panel
    # one legend above the panels: inside one it covered the bars
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside upper center", ncol=2, fontsize=8)
    return _save(fig, path)
