"""The floors of the package are checked, not hoped for: import-linter's "layers" contract.

The contract (``[tool.importlinter]`` in pyproject.toml) puts the command line on top, then the
apps, the fitting and flow stages, rendering / synthesis / models, and the base modules at the
bottom; a module may only import from its own floor's module or from below.
"""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = ROOT / "pyproject.toml"

importlinter_cli = pytest.importorskip("importlinter.cli", reason="import-linter is in the dev extra")


def _lint(config: Path, capsys) -> tuple[int, str]:
    rc = importlinter_cli.lint_imports(config_filename=str(config), no_cache=True, no_logo=True)
    return rc, capsys.readouterr().out


def test_layers_contract_is_kept(capsys):
    rc, out = _lint(PYPROJECT, capsys)
    assert rc == 0, out
    assert "facegeo floors KEPT" in out


def test_a_broken_layering_is_reported(tmp_path, capsys):
    """The same check fails when the floors are turned upside down (validate imports errors)."""
    text = PYPROJECT.read_text()
    broken = text.replace('    "imageio | metrics | fileio | paths | validate | progress",\n    "errors",\n',
                          '    "errors",\n    "imageio | metrics | fileio | paths | validate | progress",\n')
    assert broken != text, "the contract's base floors moved: update this test"
    config = tmp_path / "pyproject.toml"
    config.write_text(broken)
    rc, out = _lint(config, capsys)
    assert rc != 0
    assert "BROKEN" in out and "facegeo.validate -> facegeo.errors" in out
