"""Ship a calibrated parameter file: the [rock] of a rock calibration and the [joint] of a
joint calibration, with both calibrations' header comments, as
jaxdem/data/params/NAME.toml (loadable as ``--params NAME``).

    python benchmarks/ship_calibrated.py ROCK_PARAMS.toml JOINT_PARAMS.toml NAME [--out-dir DIR] \
        [--accept-unmet "WHY"]

Both inputs are the ``params.toml`` files that ``python -m calibrate run`` writes (or
shipped names); a calibration that did not meet its tolerances is refused, unless
--accept-unmet says why it is shipped anyway: the reason goes into the file's header,
above the properties that miss.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from jaxdem.params import JOINT_FIELDS, dump_toml, load_toml, params_path

REPO_PARAMS = Path(__file__).resolve().parents[1] / "jaxdem" / "data" / "params"


def header(path: Path) -> list[str]:
    return [line for line in path.read_text().splitlines() if line.startswith("#")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("rock")
    ap.add_argument("joint")
    ap.add_argument("name")
    ap.add_argument("--out-dir", type=Path, default=REPO_PARAMS, help="default: this checkout's jaxdem/data/params")
    ap.add_argument("--accept-unmet", metavar="WHY", help="ship a calibration that missed a tolerance, saying why")
    a = ap.parse_args(argv)
    rock_path, joint_path = params_path(a.rock), params_path(a.joint)
    rock_head, joint_head = header(rock_path), header(joint_path)
    unmet = any("NOT all within tolerance" in line for line in rock_head + joint_head)
    if unmet and not (a.accept_unmet or "").strip():
        print(f"ship_calibrated: {rock_path if any('NOT' in x for x in rock_head) else joint_path}: "
              "a calibration that did not meet its tolerances is not shipped (--accept-unmet WHY to ship it "
              "anyway)", file=sys.stderr)
        return 2
    rock, joint = load_toml(rock_path), load_toml(joint_path)
    joint_fields = {name: getattr(joint, name) for name in JOINT_FIELDS}
    params = dataclasses.replace(rock, **joint_fields)
    accepted = f"# shipped with tolerances unmet: {' '.join(a.accept_unmet.split())}\n" if unmet else ""
    text = (accepted + f"# [rock] from {rock_path.name} of the rock calibration:\n" + "\n".join(rock_head) + "\n"
            f"# [joint] from {joint_path.name}:\n" + "\n".join(joint_head) + "\n"
            + dump_toml(params))
    out = a.out_dir / f"{a.name}.toml"
    out.write_text(text)
    assert load_toml(out) == params
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
