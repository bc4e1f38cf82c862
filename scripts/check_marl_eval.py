"""Feed a `grdc report` marl_eval.json through marl-eval's own tools.

marl-eval is the `id-marl-eval` package on PyPI. Its pins (pandas 1.4.4) have no wheels for
current Pythons; this combination works on Python 3.11:

    python -m venv .venv-marl-eval
    .venv-marl-eval/bin/pip install --no-deps id-marl-eval==0.0.4
    .venv-marl-eval/bin/pip install "pandas<2.3" "numpy<2" rliable==1.2.0 seaborn colorcet \
        matplotlib jinja2 colorama tqdm "importlib-metadata<5"
    .venv-marl-eval/bin/python scripts/check_marl_eval.py report/marl_eval.json [ALGO_A ALGO_B]

It runs marl-eval's data diagnosis, `data_process_pipeline`, `create_matrices_for_rliable`,
the aggregate scores (IQM, median, mean, optimality gap), the probability of improvement of
ALGO_A over ALGO_B (default grdc, mappo), the sample-efficiency curves and the performance
profiles, for the first environment family of the file; it fails if any of them fails.
marl-eval writes its table to `aggregated_score_<metric>.csv` in the working directory.
"""
import json
import sys
import warnings

warnings.filterwarnings("ignore")
from marl_eval.utils.data_processing_utils import create_matrices_for_rliable, data_process_pipeline
from marl_eval.utils.diagnose_data_errors import DiagnoseData
from marl_eval.plotting_tools.plotting import aggregate_scores, probability_of_improvement, sample_efficiency_curves, performance_profiles

raw = json.load(open(sys.argv[1]))
env = next(iter(raw))
diag = DiagnoseData(raw_data=raw)
print("diagnose:", diag.check_data())
metric = "mean_step_reward"
processed = data_process_pipeline(raw_data=raw, metrics_to_normalize=[metric])
comp, eff = create_matrices_for_rliable(data_dictionary=processed, environment_name=env, metrics_to_normalize=[metric])
print("comparison matrix keys:", sorted(comp.keys())[:6])
fig, scores, cis = aggregate_scores(dictionary=comp, metric_name=metric, metrics_to_normalize=[metric], save_tabular_as_latex=False)
print(scores)
fig = probability_of_improvement(comp, metric_name=metric, metrics_to_normalize=[metric], algorithms_to_compare=[sys.argv[2:4] if len(sys.argv) >= 4 else ["grdc", "mappo"]])
fig, _, _ = sample_efficiency_curves(dictionary=eff, metric_name=metric, metrics_to_normalize=[metric])
fig = performance_profiles(comp, metric_name=metric, metrics_to_normalize=[metric])
print("marl-eval: pipeline, aggregate scores, probability of improvement, sample-efficiency curves and performance profiles all ran")
