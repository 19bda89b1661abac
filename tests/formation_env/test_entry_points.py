"""Entry point lookups are read once, and again after an install changes them."""

from __future__ import annotations

import time

from formation_env._entry_points import installed

GROUP = "formation_env.controllers"


def _install(folder, name: str) -> None:
    dist = folder / f"{name}-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text(
        f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n"
    )
    (dist / "entry_points.txt").write_text(f"[{GROUP}]\n{name} = {name}:make\n")


def test_a_later_install_into_a_folder_on_the_path_is_seen(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    before = installed(GROUP)
    assert "vector_field" in before and "late_plugin" not in before
    assert installed(GROUP) == before  # read once: the same again
    time.sleep(0.05)  # past the file system's clock tick
    _install(tmp_path, "late_plugin")
    after = installed(GROUP)
    assert after["late_plugin"].value == "late_plugin:make"
    after.pop("vector_field")  # a fresh dict each call: the cache is not touched
    assert "vector_field" in installed(GROUP)


def test_a_folder_added_to_the_path_is_seen(tmp_path, monkeypatch):
    _install(tmp_path, "path_plugin")
    assert "path_plugin" not in installed(GROUP)
    monkeypatch.syspath_prepend(str(tmp_path))
    assert "path_plugin" in installed(GROUP)
