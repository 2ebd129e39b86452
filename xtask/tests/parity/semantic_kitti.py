"""The SemanticKITTI development kit's own evaluator, run on a dataset and a predictions folder; prints its
scores (the kit's `--codalab` scores.txt, at full precision) as JSON on stdout.

Usage: semantic_kitti.py KIT DATASET PREDICTIONS SPLIT
KIT is a clone of github.com/PRBonn/semantic-kitti-api (evaluate_semantics.py, config/semantic-kitti.yaml);
needs numpy and pyyaml. Called by xtask/tests/kitti_parity.rs, which skips the comparison where Python, the
packages or the kit are missing. Nothing here reimplements the kit: it only runs it.
"""
import json
import os
import subprocess
import sys
import tempfile

import yaml


def main():
    kit, dataset, predictions, split = sys.argv[1:5]
    with tempfile.TemporaryDirectory() as out:
        subprocess.run(
            [sys.executable, os.path.join(kit, "evaluate_semantics.py"), "--dataset", dataset,
             "--predictions", predictions, "--split", split, "--datacfg",
             os.path.join(kit, "config", "semantic-kitti.yaml"), "--codalab", out],
            cwd=kit, check=True, stdout=sys.stderr)
        with open(os.path.join(out, "scores.txt")) as f:
            print(json.dumps(yaml.safe_load(f)))


if __name__ == "__main__":
    main()
