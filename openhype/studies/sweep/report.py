"""A sweep's results: OUT/sweep.json, OUT/sweep.md and a plot per swept key (OUT/sweep-KEY.png).

Convention: each unit gives one row of metrics (`compare.row_metrics`, IoU and accuracy in percent); a
setting's entry, one per field kind, is the mean and (population) standard deviation over its units,
that is over seeds and scenes (`compare.mean_std`). The plot of a key draws object, part and overall
mIoU and accuracy against the key's values in grid order, evenly spaced (values may be words); each
point is the mean ± std over every unit with that value, so over the other keys' values too. sweep.json
holds no timings of its own, so a resumed sweep writes the same file. Figures are matplotlib Figures on
their own Agg canvas (no pyplot); every write is atomic.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from openhype.core import atomic
from openhype.studies.compare import mean_std
from openhype.studies.sweep.grid import Axis, Setting, slug, text
from openhype.studies.sweep.plan import Chain
from openhype.studies.sweep.tasks import TaskResult

REPORTED = {"object_miou": "object mIoU", "object_acc": "object acc", "part_miou": "part mIoU",
            "part_acc": "part acc", "overall_miou": "overall mIoU", "overall_acc": "overall acc"}


def sweep_table(scenes: list[tuple[str, Path]], seeds: int, fields: list[str], preset: str | None,
                axes: list[Axis], settings: list[Setting], chains: list[Chain],
                results: list[list[TaskResult]], out: Path, encoder: str | None) -> dict[str, Any]:
    """The sweep's results as one JSON-able mapping (see the module docstring)."""
    units = []
    for chain, chain_results in zip(chains, results):
        for task, result in zip(chain.tasks, chain_results):
            if task.unit is not None:
                metrics = next(iter(result.rows.values()))  # a sweep unit has one aggregation, one row
                units.append({"scene": task.scene_name, "seed": task.seed, "setting": task.setting,
                              "field": task.unit.kind, "run": str(task.run.relative_to(out)),
                              "record": task.unit.name, "metrics": metrics})
    rows = []
    for kind in fields:
        for setting in settings:
            mine = [u["metrics"] for u in units if u["field"] == kind and u["setting"] == setting.name]
            rows.append({"setting": setting.name, "values": {key: value for key, value in setting.values},
                         "field": kind, "units": len(mine), **mean_std(mine)})
    return {"scenes": [name for name, _ in scenes], "scene_paths": [str(path) for _, path in scenes],
            "seeds": seeds, "fields": fields, "preset": preset, "encoder": encoder,
            "axes": [{"key": axis.key, "values": list(axis.values)} for axis in axes],
            "settings": rows, "units": units}


def _cell(value: dict[str, float] | None, spread: bool) -> str:
    if value is None:
        return "–"
    return f"{value['mean']:.1f} ± {value['std']:.1f}" if spread else f"{value['mean']:.1f}"


def sweep_markdown(table: dict[str, Any]) -> str:
    """The sweep's table as Markdown: one table per field kind, one row per setting."""
    keys = [axis["key"] for axis in table["axes"]]
    runs = len(table["scenes"]) * table["seeds"]
    lines = [f"# Sweep over {' × '.join(f'`{key}`' for key in keys)}", "",
             f"Scenes: {', '.join(table['scenes'])}. Seeds of the encoder noise: {table['seeds']}. "
             f"Encoder: {table['encoder']}. IoU and accuracy in percent"
             + (f", mean ± std over {runs} runs (seeds × scenes)." if runs > 1 else "."), ""]
    headers = keys + list(REPORTED.values())
    for kind in table["fields"]:
        lines += [f"## {kind}", "", "| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
        for row in (r for r in table["settings"] if r["field"] == kind):
            cells = [text(row["values"][key]) for key in keys]
            cells += [_cell(row[metric], runs > 1) for metric in REPORTED]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    lines.append("Plots: " + ", ".join(f"`{plot_name(key)}`" for key in keys))
    return "\n".join(lines) + "\n"


def plot_name(key: str) -> str:
    return f"sweep-{slug(((key, ''),)).rstrip('=')}.png"


def _statistics(units: list[dict], kind: str, key: str, value: Any, metric: str) -> tuple[float, float]:
    import numpy as np

    numbers = [u["metrics"][metric] for u in units if u["field"] == kind and u["values"][key] == value
               and u["metrics"].get(metric) is not None]
    return (float(np.mean(numbers)), float(np.std(numbers))) if numbers else (float("nan"), 0.0)


def plot_key(table: dict[str, Any], axis: dict[str, Any]) -> bytes:
    """PNG bytes of the plot of one swept key (mIoU and accuracy panels)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    values = {setting["setting"]: setting["values"] for setting in table["settings"]}
    units = [{**u, "values": values[u["setting"]]} for u in table["units"]]
    positions = list(range(len(axis["values"])))
    figure = Figure(figsize=(9, 3.6), dpi=100)
    FigureCanvasAgg(figure)
    for panel, (suffix, title) in enumerate((("miou", "mIoU (%)"), ("acc", "accuracy (%)"))):
        ax = figure.add_subplot(1, 2, panel + 1)
        for kind in table["fields"]:
            for part in ("object", "part", "overall"):
                stats = [_statistics(units, kind, axis["key"], value, f"{part}_{suffix}") for value in axis["values"]]
                label = part if len(table["fields"]) == 1 else f"{kind} {part}"
                ax.errorbar(positions, [m for m, _ in stats], yerr=[s for _, s in stats], marker="o",
                            capsize=3, label=label)
        ax.set_xticks(positions, [text(value) for value in axis["values"]])
        ax.set_xlim(-0.4, len(positions) - 0.6)
        ax.set_xlabel(axis["key"])
        ax.set_ylabel(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    others = len(table["axes"]) > 1
    figure.suptitle(f"{axis['key']}: mean ± std over seeds and scenes"
                    + (" and the other swept keys" if others else ""), fontsize=10)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


def write_report(table: dict[str, Any], out: Path) -> list[Path]:
    """Write sweep.json, sweep.md and the plots; returns their paths."""
    written = [out / "sweep.json", out / "sweep.md"]
    atomic.write_json(written[0], table)
    atomic.write_text(written[1], sweep_markdown(table))
    for axis in table["axes"]:
        written.append(out / plot_name(axis["key"]))
        atomic.write_bytes(written[-1], plot_key(table, axis))
    return written
