"""The paper's evaluation (AdaMap, SEC '23, Sec. 5 and 6), reproduced from fleet runs.

A preset (`presets.py`) names the systems and the sweeps; `plan.py` turns it into run points
(one fleet configuration each); `runs.py` runs a point through a fleet runner, or finds it
already complete (resume); `metrics.py` reads a run folder into the figures of results.json;
`figures.py`, `tables.py`, `checks.py` and `report.py` draw, tabulate, check and write the
report. Every number comes from the run folders; the paper's own numbers (`paper.py`) are
shown beside ours, labelled "paper". The library never starts processes itself: the fleet
runner (`launch.fleet.run_fleet`) is passed in by the CLI.
"""

from adamap.evaluation.evaluate import EvaluationResult, evaluate
from adamap.evaluation.presets import PRESETS, Overrides, Preset

__all__ = ["EvaluationResult", "Overrides", "PRESETS", "Preset", "evaluate"]
