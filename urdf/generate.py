"""Regenerate ``urdf/harpy.urdf`` from the default parameters: ``python urdf/generate.py``.

A test fails when the checked-in file differs from what this writes.
"""

from pathlib import Path

from harpy.dynamics.urdf import urdf_text

if __name__ == "__main__":
    target = Path(__file__).with_name("harpy.urdf")
    target.write_text(urdf_text())
    print(f"wrote {target}")
