"""Copies and edits of shipped model files, shared by the model-file tests."""

from __future__ import annotations

import json
import shutil
import zipfile

from agents.presets import pretrained
from agents.runstate import sha256_file


def copy_model(tmp_path, key, name="model"):
    """The shipped model ``key = (scenario, algo)`` copied, with its metadata."""
    source = pretrained()[key]
    target = tmp_path / f"{name}.zip"
    shutil.copy(source, target)
    shutil.copy(source.with_suffix(".json"), target.with_suffix(".json"))
    return target


def edit_meta(path, **changes):
    """Change fields of a model's metadata file; return the new metadata."""
    meta_file = path.with_suffix(".json")
    meta = json.loads(meta_file.read_text())
    meta.update(changes)
    meta_file.write_text(json.dumps(meta))
    return meta


def rewrite_zip(path, name, payload):
    """Replace one member of a model zip, and the metadata's hash to match."""
    with zipfile.ZipFile(path) as archive:
        members = {i.filename: archive.read(i.filename) for i in archive.infolist()}
    members[name] = payload
    with zipfile.ZipFile(path, "w") as archive:
        for member, data in members.items():
            archive.writestr(member, data)
    edit_meta(path, sha256=sha256_file(path))
