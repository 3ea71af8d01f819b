"""The README's Python code blocks run as written, one after the other in one namespace (the
first block makes the inputs the later ones use)."""

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_blocks_run_as_written():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert len(blocks) >= 5
    namespace = {}
    for k, block in enumerate(blocks):
        exec(compile(block, f"README.md python block {k + 1}", "exec"), namespace)
    # What the blocks compute is right, not only free of exceptions.
    scene, res = namespace["scene"], namespace["res"]
    truth = [c.focal_length for c in scene.cameras]
    assert np.allclose(res.focal_lengths, truth, rtol=1e-3)
    assert len(namespace["cloud"].xyz) == 200
    assert namespace["mask"].sum() > 150
    rec = namespace["rec"]
    assert all(abs(c.focal_length / f - 1) < 0.01 for c, f in zip(rec.refinement.cameras, (900.0, 1050.0, 1200.0)))
