"""Writes notebooks/walkthrough.ipynb (the source of truth for its cells)."""

from pathlib import Path

import nbformat as nbf

cells = []


def md(text: str) -> None:
    cells.append(nbf.v4.new_markdown_cell(text))


def code(text: str) -> None:
    cells.append(nbf.v4.new_code_cell(text))



md("""# mergebench walk-through

From a merge case to a fatality-aware score, on a small synthetic data set:

1. simulate interactive ramp merges (I-80-like, the same generator `mergebench bench` uses),
2. look at one case and render it,
3. turn cases into prediction samples (prototypes, criticality, ground truth),
4. train predictors and score them with the Brier score and its fatality-aware split
   (G, conservatism C, non-defensiveness D),
5. ask the environment a *what-if* question: how will the target react to each host plan?

Set `MERGEBENCH_NB_FAST=1` for a tiny budget (the test suite does).""")

code("""import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Image, display

FAST = os.environ.get("MERGEBENCH_NB_FAST") == "1"
N_CASES = 16 if FAST else 60
OUT = Path(os.environ.get("MERGEBENCH_NB_OUT", tempfile.mkdtemp(prefix="mergebench_nb_")))
OUT.mkdir(parents=True, exist_ok=True)
print("fast mode:", FAST, "| outputs in", OUT)""")

md("## 1. Simulate merge cases")
code("""from merge_env.data.synthetic import generate_cases
from merge_env.road import RoadGeometry

road = RoadGeometry.i80()
cases = generate_cases(N_CASES, seed=0, preset="i80_congested")
outcomes = [c.outcome.value for c in cases]
print(f"{len(cases)} cases: {outcomes.count('yield')} yield, {outcomes.count('pass')} pass")""")

md("## 2. One case: who is who, and what happened")
code("""case = cases[0]
print(case.case_id, "| outcome:", case.outcome.value, "| merge frame:", case.merge_frame,
      "| interaction starts:", case.interaction_start)
t = (case.host.frames - case.first_frame) * case.dt
fig, ax = plt.subplots(figsize=(7, 4))
for tr, name, col in [(case.host, "host (merging)", "tab:red"), (case.target, "target", "tab:blue"),
                      (case.front, "front", "tab:cyan")]:
    ax.plot(t, tr.x, color=col, label=name)
ax.axvline((case.merge_frame - case.first_frame) * case.dt, color="k", ls=":", label="merge frame")
ax.set_xlabel("time [s]"); ax.set_ylabel("longitudinal position x [m]"); ax.legend()
fig.savefig(OUT / "case_xt.png", dpi=90); plt.close(fig); display(Image(filename=str(OUT / "case_xt.png")))
print("saved", OUT / "case_xt.png")""")

code("""from merge_env.envs.render import case_frames, render_episode_gif

gif = render_episode_gif(case, OUT / "case.gif", road=road, step=5 if FAST else 2)
display(Image(filename=str(gif)))
frame = case_frames(case, road, step=10_000)[0]
print("rendered", gif.name, "| first frame shape:", frame.shape)""")

md("""## 3. Prediction samples

Every frame from the start of the interaction until the merge is a sample: the history of
host, target and front, the host's (logged) plan over 3 s, the M = 4 prototype reactions of
the target for that plan, their criticality (1/TTC to the merging point), and the prototype
nearest to what the target really did.""")
code("""from merge_env.prediction.labelling import build_samples
from merge_env.samples import split_by_case

samples = build_samples(cases, road)
train_idx, test_idx = split_by_case(samples.case_id, 0.25, seed=0)
train, test = samples.subset(train_idx), samples.subset(test_idx)
print(f"{len(samples)} samples -> {len(train)} train / {len(test)} test (split by case)")
print("patterns:", samples.pattern_names)
print("ground truth share:", np.round(np.bincount(samples.gt, minlength=4) / len(samples), 2))""")

md("## 4. Train and score predictors")
code("""from eval.bootstrap import bootstrap_metrics
from eval.metrics import brier_decomposition
from eval.report import format_table, summary_lines
from predictors.registry import make

names = ("uniform", "cv", "irl") if FAST else ("uniform", "cv", "hmm", "irl")
models, scores = {}, {}
for name in names:
    models[name] = make(name, random_state=0).fit(train)
    probs = models[name].predict_proba(test.queries)
    r = brier_decomposition(probs, test.gt, test.queries.criticality)
    ci = bootstrap_metrics(probs, test.gt, test.queries.criticality, test.case_id, n_boot=200)["ci"]
    scores[name] = {k: float(r[k]) for k in ("B", "G", "C", "D", "Bc")} | {
        "n_samples": int(r["n_samples"]), "normalisation": "global", "ci": ci}
results = {"predictors": scores, "n_bootstrap": 200, "ci_level": 0.95}
print(format_table(results, with_paper=False))
print("\\n".join(summary_lines(results)))""")

code("""from eval.plots import plot_probability_vs_criticality, plot_reliability, plot_xt

i = int(np.argmax(test.gt <= 1)) if np.any(test.gt <= 1) else 0
fig = plot_xt(test, i, probs={n: m.predict_proba(test.queries.subset([i]))[0] for n, m in models.items()})
fig.savefig(OUT / "xt_sample.png", dpi=90); plt.close(fig); display(Image(filename=str(OUT / "xt_sample.png")))
fig = plot_probability_vs_criticality(models["irl"].predict_proba(test.queries), test.gt,
                                      test.queries.criticality, title="irl")
fig.savefig(OUT / "criticality_irl.png", dpi=90); plt.close(fig); display(Image(filename=str(OUT / "criticality_irl.png")))
fig = plot_reliability({n: m.predict_proba(test.queries) for n, m in models.items()}, test.gt)
fig.savefig(OUT / "reliability.png", dpi=90); plt.close(fig); display(Image(filename=str(OUT / "reliability.png")))
print("plots:", sorted(p.name for p in OUT.glob("*.png")))""")

md("""## 5. What if the host takes this plan?

The environment answers from its current state, for K candidate host plans at once, without
advancing or changing itself.""")
code("""from merge_env import RampMergeParallelEnv
from merge_env.prediction.prototypes import make_host_plans

env = RampMergeParallelEnv()
env.reset(seed=3)
history, dims = env.scene_history()
plans = make_host_plans(history, dims, env.road)  # HostPlans: plans (K, T, 2) and their names
before = env.state().copy()
answer = env.what_if(plans, models["irl"])  # keeps the plans' names and order
plan_names = answer.plan_names
assert np.array_equal(before, env.state()), "what-if must not change the environment"
print("plans:", plan_names)
print("patterns:", answer.pattern_names)
expected_cr = answer.expected_criticality()
for k, name in enumerate(plan_names):
    p = ", ".join(f"{x:.2f}" for x in answer.probs[k])
    print(f"{name:>13}: P = [{p}]  expected Cr = {expected_cr[k]:.3f} 1/s")""")

nb = nbf.v4.new_notebook(cells=cells, metadata={
    "kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"},
    "language_info": {"name": "python"}})
nbf.write(nb, Path(__file__).resolve().parents[1] / "notebooks" / "walkthrough.ipynb")
