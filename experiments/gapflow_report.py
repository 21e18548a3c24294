"""Round 9's GapFlow tables (docs/log/round-9.md) from the studies' committed results.

    python experiments/gapflow_report.py collect out/gap      # the runs' validation curves -> docs/results/gapflow_levers.json
    python experiments/gapflow_report.py page                 # the tables, as markdown

The GapFlow was not adopted (round 9), so these tables live in the round's log, not in
docs/RESULTS.md (whose summary and targets name the outcome).  ``collect`` reads each lever's run log (``train-gap``'s log.jsonl: the validation error every 500
steps, the mean of 8 draws and of the mean head) into a small committed file.  ``page`` builds the
tables: the levers on validation; the chosen fill's test table against every classical baseline
(docs/results/gapflow_test.json, a `gap_table.py --methods gap` run on the masks of
practice_fills_test.json, merged with it); its validation table; the out-of-content study
(docs/results/out_of_content.json); the fill settings (docs/results/choose_gap_val.json).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
sys.path.insert(0, str(Path(__file__).resolve().parent))
from gap_table import CLASSICAL  # noqa: E402

#: lever -> (run folder under the collect root, what it is)
LEVERS = {
    "plain": ("plain", "GapFlow, hidden coordinates at 0 in the input, likelihood only (6.1 M parameters; stopped at 3,500 steps)"),
    "mean head": ("head", "+ a mean head, squared error beside the likelihood (6.2 M; stopped at 2,500)"),
    "on the joint Gaussian, v1": ("resid_v1", "+ the joint Gaussian's fill as input and as the centre the head corrects, "
                                              "residual in standardised units (3.1 M: width 192, 6 steps, MLPs of 384; "
                                              "stopped at 1,000)"),
    "on the joint Gaussian": ("main", "the same, the residual in units of its typical size per coordinate (resid_scale), "
                                      "the head trained by its squared error alone (3.1 M)"),
}
JG_VAL = "joint_gaussian"


def collect(root: Path) -> None:
    out = {}
    for lever, (folder, what) in LEVERS.items():
        log = root / folder / "log.jsonl"
        if not log.exists():
            continue
        rows = [json.loads(line) for line in log.read_text().splitlines()]
        out[lever] = {"what": what, "run": str(root / folder),
                      "curve": [{"step": r["step"], "wall_s": r["wall_s"], **{k: round(v, 4) for k, v in r["val_error_cm"].items()}}
                                for r in rows]}
    (RESULTS / "gapflow_levers.json").write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {RESULTS / 'gapflow_levers.json'}")


def _cells(paths: list[Path]) -> dict:
    cell = {}
    for p in paths:
        for r in json.loads(p.read_text())["rows"]:
            cell.setdefault((r["joints"], r["kind"], r["method"]), r)
    return cell


def _ratio_table(name: str, caption: str, paths: list[Path], command: str) -> dict:
    cell = _cells(paths)
    settings = []
    for j, k, _ in cell:
        if (j, k) not in settings:
            settings.append((j, k))
    rows = []
    for j, k in settings:
        gap = cell.get((j, k, "gap"))
        classical = [(cell[(j, k, b)]["error_cm"], b) for b in CLASSICAL if (j, k, b) in cell]
        if gap is None or not classical:
            continue
        best, which = min(classical)
        jg = cell[(j, k, JG_VAL)]
        truth = cell.get((j, k, "ground truth"), {})
        rows.append([f"{k}, {j}", f"{which} {best:.3f}", f"{gap['error_cm']:.3f}", f"**{gap['error_cm'] / best:.2f}**",
                     f"{gap['bone_rmse_cm']:.3f} / {jg['bone_rmse_cm']:.3f}",
                     f"{gap['skate_cm_s']:.1f} / {truth.get('skate_cm_s', float('nan')):.1f}"])
    return {"name": name, "caption": caption,
            "columns": ["setting", "best classical (cm)", "gap (cm)", "gap / best", "bone RMSE gap / JG (cm)",
                        "skate gap / truth (cm/s)"],
            "rows": rows, "source": {"log": "docs/log/round-9.md", "command": command}}


def page() -> None:
    tables = []
    levers = json.loads((RESULTS / "gapflow_levers.json").read_text())
    rows = []
    for lever, d in levers.items():
        r = min(d["curve"], key=lambda x: x.get("head_mean", x["mean"]))  # the run's best point
        rows.append([lever, r["step"], round(r["wall_s"] / 60, 1), r["mean"], r.get("head_mean", "-")])
    tables.append({"name": "levers", "caption": "GapFlow levers on validation (cm, mean over 8 settings: paper protocol and "
                   "1-s gaps x right arm, left leg, both, 4 random; every 2nd window, seed-1 masks), each run's best point; "
                   "the joint Gaussian there: **1.18**. None beat it: not adopted, nothing shipped. Each lever and the curves: "
                   "docs/log/round-9.md.",
                   "columns": ["lever", "step", "CPU min", "mean of 8 draws", "mean head"],
                   "rows": rows, "source": {"log": "docs/log/round-9.md, \"Levers\"",
                                            "command": "graphmoglow train-gap (docs/log/round-9.md); python experiments/gapflow_report.py collect out/gap"}})
    for split, practice in (("test", "practice_fills_test.json"), ("val", "practice_fills_val.json")):
        mine = RESULTS / f"gapflow_{split}.json"
        if mine.exists():
            seed = 2 if split == "test" else 1
            tables.append(_ratio_table(
                f"gapflow_{split}", f"The shipped GapFlow's fill (`reconstruct`'s default, `gapflow-bandai2`) against the best "
                f"classical fill of each row ({', '.join(CLASSICAL)}), {split} split, every window, seed-{seed} masks. "
                "Target (issue 22): <= 0.7 in the 16 cells of the paper protocol and the 0.25 / 0.5 / 1 s gaps.",
                [mine, RESULTS / practice],
                f"python experiments/gap_table.py --data prepared/bandai --split {split} --seed {seed} --methods gap "
                f"--checkpoint gap=gapflow-bandai2 --out docs/results/gapflow_{split}.json; python experiments/gap_table.py "
                f"--show docs/results/gapflow_{split}.json docs/results/{practice}"))
    ooc = RESULTS / "out_of_content.json"
    if ooc.exists():
        d = json.loads(ooc.read_text())
        cell = {(r["joints"], r["kind"], r["method"]): r["error_cm"] for r in d["rows"]}
        methods = list(dict.fromkeys(r["method"] for r in d["rows"]))
        rows = []
        for j, k in dict.fromkeys((r["joints"], r["kind"]) for r in d["rows"]):
            v = [cell[(j, k, m)] for m in methods]
            rows.append([f"{k}, {j}", *[f"{x:.3f}" for x in v], f"{cell[(j, k, 'gap (without)')] / cell[(j, k, 'joint_gaussian (without)')]:.2f}"])
        tables.append({"name": "out_of_content", "caption": f"Out of content: every `{d['exclude']}` clip left out of training "
                       f"(GapFlow and joint Gaussian alike), then those clips' training-split windows filled ({d['n_windows']} "
                       "windows, seed-1 masks). Hidden-marker error (cm).",
                       "columns": ["setting", *methods, "gap (without) / JG (without)"], "rows": rows,
                       "source": {"log": "docs/log/round-9.md, \"Out of content\"", "command": d["command"]}})
    from results_page import render_table

    for t in tables:
        print("\n".join(render_table(t)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["collect", "page"])
    ap.add_argument("root", nargs="?", default="out/gap")
    a = ap.parse_args()
    collect(Path(a.root)) if a.what == "collect" else page()
    return 0


if __name__ == "__main__":
    sys.exit(main())
