"""The nuScenes devkit's own lidarseg submission check and evaluation, run on a devkit root and a results
folder; prints the evaluation as JSON (NaN as null) on stdout.

Usage: nuscenes_lidarseg.py DATAROOT VERSION RESULTS EVAL_SET
Needs the devkit (`pip install nuscenes-devkit`). Called by xtask/tests/nuscenes.rs, which skips the
comparison where Python or the devkit is missing. Nothing here reimplements the devkit: it only calls it.
"""
import json
import math
import sys

from nuscenes import NuScenes
from nuscenes.eval.lidarseg.evaluate import LidarSegEval
from nuscenes.eval.lidarseg.validate_submission import validate_submission


def nan_as_none(v):
    if isinstance(v, dict):
        return {k: nan_as_none(x) for k, x in v.items()}
    if isinstance(v, float) and math.isnan(v):
        return None
    return v


def main():
    dataroot, version, results, eval_set = sys.argv[1:5]
    nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
    # Raises AssertionError (non-zero exit) on any violation: folder layout, meta block, a file per key
    # frame, one prediction per point, values in 1..16.
    validate_submission(nusc, results, eval_set, verbose=False)
    scores = LidarSegEval(nusc, results, eval_set, verbose=False).evaluate()
    scores = {k: (float(v) if not isinstance(v, dict) else {n: float(x) for n, x in v.items()}) for k, v in scores.items()}
    print(json.dumps(nan_as_none(scores)))


if __name__ == "__main__":
    main()
