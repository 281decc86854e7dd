"""Rich tables for the printed summaries: one constructor, so every table reads alike."""

from __future__ import annotations

from collections.abc import Iterable

from rich.table import Table


def table(title: str, columns: Iterable[str]) -> Table:
    """A table titled ``title`` with right-aligned ``columns`` (numbers line up)."""
    t = Table(title=title)
    for col in columns:
        t.add_column(col, justify="right")
    return t


def print_validation(console, results) -> None:
    """The validation table: per road, MuJoCo with the surrogate in brackets (``dhp.evaluate.validate``)."""
    t = table("Validation: tuned controller in MuJoCo (surrogate in brackets)",
              ("road", "max |y_e| m", "rms y_e m", "sust. a_y m/s^2", "U2 steady a_y", "mean v m/s", "status",
               "pass"))
    for r in results:
        m, s = r.metrics["mujoco"], r.metrics["surrogate"]
        t.add_row(r.name, f"{m['max_abs_ye']:.2f} ({s['max_abs_ye']:.2f})",
                  f"{m['rms_ye']:.2f} ({s['rms_ye']:.2f})",
                  f"{m['max_sustained_lat_acc']:.2f} ({s['max_sustained_lat_acc']:.2f})",
                  f"{m['u2_steady_lat_acc']:.2f}", f"{m['mean_speed']:.1f} ({s['mean_speed']:.1f})", m["status"],
                  "yes" if r.metrics["passed"] else "no")
    console.print(t)


def print_comparison(console, doc: dict) -> None:
    """The comparison table of a ``comparison.json`` document (``dhp.evaluate.compare``)."""
    names = doc["controllers"]
    t = Table(title="J (U2, integrated) in MuJoCo \\[surrogate]; max |y_e| m; sustained a_y m/s^2 "
                    "(J*: its trajectory's, on the surrogate)")
    t.add_column("road")
    for n in names:
        t.add_column(n, justify="right")
    has_opt = any("optimal" in r for r in doc["roads"].values())
    if has_opt:
        t.add_column("J* \\[surrogate]", justify="right")
    t.add_column("J_dhp/J_lqr", justify="right")
    if has_opt:
        t.add_column("J_dhp/J*", justify="right")
    for road, row in doc["roads"].items():
        cells = []
        for n in names:
            m, s = row[n]["mujoco"], row[n]["surrogate"]
            cells.append(f"{m['cost']:.2f} \\[{s['cost']:.2f}]\n"
                         f"{m['max_abs_ye']:.2f} m, {m['max_sustained_lat_acc']:.2f}")
        if has_opt:
            o = row["optimal"]["surrogate"]
            cells.append(f"\\[{o['cost']:.2f}]\n\\[{o['max_abs_ye']:.2f} m, {o['max_sustained_lat_acc']:.2f}]")
        cells.append(f"{row['ratio_dhp_lqr_mujoco']:.2f}")
        if has_opt:
            cells.append(f"{row['ratio_dhp_optimal_surrogate']:.2f}")
        t.add_row(road, *cells)
    console.print(t)
    if "summary" in doc:  # written before the summary existed: the table alone
        print_comparison_summary(console, doc["summary"])


def print_comparison_summary(console, summary: dict) -> None:
    """Every controller over the comparison's roads in MuJoCo, and DHP's roads over the LQR's line."""
    t = table("Over the roads, in MuJoCo", ("controller", "roads", "crashes", "on the envelope goal",
                                             "worst max |y_e| m", "worst a_y above U2's level", "ΣJ"))
    for name, s in summary["controllers"].items():
        t.add_row(name, str(s["roads"]), str(s["crashes"]), str(s["meet_envelope_goal"]),
                  f"{s['worst_max_abs_ye']:.2f}", f"{s['worst_lat_acc_over_u2_steady']:+.2f}", f"{s['total_cost']:.1f}")
    console.print(t)
    line, over = summary["lqr_line"], summary["dhp_over_lqr_line"]
    console.print(f"J_dhp > {line['factor']:g} J_lqr + {line['margin']:g} on {len(over)} road" + ("" if len(over) == 1
                  else "s") + (f": {', '.join(over)}" if over else ""))


def _zone_opened(time: float | None) -> str:
    """When a drive's dead zone opened (``AdaptConfig.dead_zone``): learning may start from then on."""
    return "never" if time is None else f"{time:.1f} s"


def print_adapt(console, doc: dict) -> None:
    """Each road frozen beside adapting (``dhpcar adapt``), a worse adapting J in yellow."""
    s = doc["summary"]
    t = table(f"Online DHP in MuJoCo: {s['roads']} roads, {s['rolled_back']} rolled back, {s['diverged']} diverged",
              ("road", "J frozen", "J adapting", "ratio", "max |y_e| frozen", "adapting", "dead zone opened", "updates",
               "events"))
    for name, r in doc["roads"].items():
        ratio = f"{r['cost_ratio']:.2f}"
        t.add_row(name, f"{r['frozen']['cost']:.2f}", f"{r['adapting']['cost']:.2f}",
                  ratio if r["cost_ratio"] <= 1.05 else f"[yellow]{ratio}[/]", f"{r['frozen']['max_abs_ye']:.2f}",
                  f"{r['adapting']['max_abs_ye']:.2f}", _zone_opened(r.get("learning_from", 0.0)), str(r["updates"]),
                  ", ".join(f"{e['kind']} at {e['time']:.1f} s" for e in r["events"]) or "-")
    console.print(t)
    if doc.get("drives", 1) > 1:
        rows = doc["roads"].values()
        kept = sum(r["kept"]["drive"] is not None for r in rows)
        console.print(f"kept an adapted controller on {kept} of {len(rows)} roads (the best clean drive that beat the "
                      f"frozen one), driven frozen once more: ΣJ {sum(r['frozen']['cost'] for r in rows):.2f} -> "
                      f"{sum(r['kept']['metrics']['cost'] for r in rows):.2f}, worst max |y_e| "
                      f"{max(r['frozen']['max_abs_ye'] for r in rows):.2f} -> "
                      f"{max(r['kept']['metrics']['max_abs_ye'] for r in rows):.2f} m")


def sweep_modes(summary: dict, adapting: str = "adapting") -> dict[str, list[dict]]:
    """A sweep summary's modes by the names its table and figure give them (``adapting``: the adapting
    mode's), each its passes per steering-delay bin (``dhp.evaluate.sweep.by_steering_delay``): frozen,
    adapting, the references, and the re-identified cases (the sweep's first N: their bins hold fewer)."""
    modes = {"frozen": summary, **({adapting: summary["adapting"]} if "adapting" in summary else {}),
             **summary.get("references", {})}
    if "by_steering_delay" in summary.get("reidentified", {}):  # none when every re-identification failed
        modes["re-identified"] = summary["reidentified"]  # "passed/cases" in the table, "21 / 24" in the figure
    return {name: mode["by_steering_delay"] for name, mode in modes.items()}


def print_sweep(console, results: list[dict], summary: dict) -> None:
    """The robustness sweep's cases (``dhp.evaluate.sweep``), failures in red."""
    t = table(f"Robustness sweep: {summary['passed']}/{summary['cases']} cases within 1 m, no crash",
              ("case", "road", "mass", "cg m", "mu", "delays ms", "noise", "gust N", "max |y_e| m", "sust. a_y",
               "status"))
    for r in results:
        c, m = r["case"], r["metrics"]
        t.add_row(str(c["index"]), c["road"], f"{c['mass_scale']:.2f}", f"{c['cg_shift']:+.2f}",
                  f"{c['friction']:.2f}", f"{c['steer_delay'] * 1e3:.0f}/{c['drive_delay'] * 1e3:.0f}",
                  f"{c['sensor_noise']:.2f}", f"{c['gust']:.0f}", f"{m['max_abs_ye']:.2f}",
                  f"{m['max_sustained_lat_acc']:.1f}", m["status"] if m["passed"] else f"[red]{m['status']}[/]")
    console.print(t)
    modes = sweep_modes(summary)
    del modes["frozen"]
    bins = table("Pass rate by steering delay: " + " / ".join(("frozen", *modes)),
                 ("steering delay ms", "cases", "frozen", *modes))

    def passes(rows: list[dict], cases: int | None = None) -> str:  # "passed/cases" where a mode has fewer cases
        passed, held = sum(b["passed"] for b in rows), sum(b["cases"] for b in rows)
        return str(passed) if held == cases else f"{passed}/{held}" if held else "-"

    for k, b in enumerate(summary["by_steering_delay"]):
        key = b["steer_delay_ms"]
        bins.add_row(f"{key[0]:.0f}-{key[1]:.0f}", str(b["cases"]), str(b["passed"]),
                     *(passes([mode[k]], b["cases"]) for mode in modes.values()))
    bins.add_row("all", str(summary["cases"]), str(summary["passed"]),
                 *(passes(mode, summary["cases"]) for mode in modes.values()))
    console.print(bins)
    adapting = summary.get("adapting")
    if adapting and "dead_zone_opened" in adapting:
        events = ", ".join(f"{kind} {n}" for kind, n in adapting["cases_with_event"].items()) or "no events"
        worse = adapting.get("cases_worse")  # a sweep.json from before the list: the count alone
        which = f"; cases {', '.join(map(str, worse))}" if worse else ""
        console.print(f"adapting: the dead zone opened on {adapting['dead_zone_opened']} of {adapting['cases']} "
                      f"cases; cases with each event: {events}; {adapting['cases_worse_by_over_0.1_m']} more than "
                      f"0.1 m worse than frozen (worst {adapting['worst_max_abs_ye_change']:+.2f} m{which})")
        judged = adapting.get("over_noise_draws")
        if judged:
            worse_mean = judged["cases_worse_on_the_mean"]
            console.print(f"over {judged['draws']} sensor-noise draws each ({judged['judged']} cases that ended more "
                          f"than {judged['over']:g} m worse): {len(worse_mean)} more than 0.1 m worse on the mean"
                          + (f" (cases {', '.join(map(str, worse_mean))})" if worse_mean else ""))
    again = summary.get("reidentified")
    if again:
        console.print(f"re-identified (the first {again['cases'] + again['failed']} cases, each car identified and a "
                      f"controller tuned on it): {again.get('passed', 0)} passed, against "
                      f"{again['frozen_passed_on_these']} frozen on the same cases; {again['failed']} failed to tune")
