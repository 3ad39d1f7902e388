"""Every public module, class and function of the packages says what it is."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

PACKAGES = ("heli_service", "drivers", "dashboards")


def _public_objects():
    for package in PACKAGES:
        root = importlib.import_module(package)
        yield package, root
        for info in pkgutil.walk_packages(root.__path__, f"{package}."):
            module = importlib.import_module(info.name)
            yield info.name, module
            for name, obj in vars(module).items():
                if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
                    continue
                if inspect.isfunction(obj) or inspect.isclass(obj):
                    yield f"{info.name}.{name}", obj


def test_public_api_is_documented():
    undocumented = []
    for name, obj in _public_objects():
        doc = obj.__doc__  # not inspect.getdoc: that would inherit a base class's text
        generated = inspect.isclass(obj) and (doc or "").startswith(f"{obj.__name__}(")
        if not doc or generated:  # dataclasses get a signature as a docstring by default
            undocumented.append(name)
    assert undocumented == []


def test_the_readmes_config_examples_are_valid_configs(tmp_path):
    """Every ```toml block of the README loads as a config file (what a reader copies works),
    but the tutorial's package file (`heli-smc/pyproject.toml`, which test_plugins installs)."""
    import re
    from pathlib import Path

    from heli_service import config

    readme = (Path(__file__).parent.parent / "README.md").read_text()
    readme = re.sub(r"`[\w-]+/pyproject.toml`:\n\n```toml\n.*?```", "", readme, flags=re.S)
    blocks = re.findall(r"```toml\n(.*?)```", readme, flags=re.S)
    assert len(blocks) >= 2
    for i, block in enumerate(blocks):
        path = tmp_path / f"example{i}.toml"
        path.write_text(block)
        config.load(path)  # a ConfigError names the block's problem
