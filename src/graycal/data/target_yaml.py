"""Target files (Kalibr's target YAML, basalt's aprilgrid JSON) <-> target definitions
(``models.target``)."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from graycal.errors import InputError
from graycal.models.target import Target, target_from_dict, target_to_kalibr_dict


def read_target_yaml(path: str | Path) -> Target:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(path, "target file not found") from None
    except IsADirectoryError:
        raise InputError(path, "is a folder, not a target file") from None
    except UnicodeDecodeError:
        raise InputError(path, "not a text file (a Kalibr target YAML is text)") from None
    except OSError as e:
        raise InputError(path, f"cannot read target file ({e.strerror})") from None
    try:
        d = json.loads(text) if path.suffix.lower() == ".json" else yaml.safe_load(text)
    except json.JSONDecodeError as e:
        raise InputError(path, f"not valid JSON ({e.msg} at line {e.lineno})") from None
    except yaml.YAMLError as e:
        raise InputError(path, f"not valid YAML ({str(e).splitlines()[0]})") from None
    if path.suffix.lower() == ".json" and isinstance(d, dict) and "target_type" not in d and "tagCols" in d:
        d = {"target_type": "aprilgrid", **d}  # basalt's aprilgrid JSON
    return target_from_dict(d, path)


def write_target_yaml(path: str | Path, target: Target) -> None:
    Path(path).write_text(yaml.safe_dump(target_to_kalibr_dict(target), sort_keys=False))
