"""Pytest hooks for the whole run: every notebook must be collected, and a clear closing line."""

from __future__ import annotations

from pathlib import Path

import pytest

from tsmask_lite.utils.runtime import configure_rendering

configure_rendering()   # MUJOCO_GL before any test imports mujoco, also when pytest is run directly

ROOT = Path(__file__).resolve().parent
NOTEBOOKS = ROOT / "notebooks"
_CLOSING = pytest.StashKey[tuple[str, bool]]()


def _notebook_of(item: pytest.Item) -> str | None:
    path = Path(str(item.fspath))
    return path.name if path.suffix == ".ipynb" else None


def pytest_collection_finish(session: pytest.Session) -> None:
    """When the run covers notebooks/, refuse to pass silently if nbval did not collect them all."""
    asked = [Path(a.split("::")[0]).resolve() for a in session.config.args]
    if not any(p == NOTEBOOKS or NOTEBOOKS.is_relative_to(p) for p in asked):
        return
    expected = {p.name for p in NOTEBOOKS.glob("*.ipynb")}
    collected = {n for n in map(_notebook_of, session.items) if n}
    missing = sorted(expected - collected)
    if missing and not session.config.getoption("-k") and not session.config.getoption("-m"):
        raise pytest.UsageError(
            f"notebooks not collected: {missing}; run pytest with --nbval-lax (is nbval installed?)"
        )


def pytest_terminal_summary(terminalreporter, exitstatus: int, config: pytest.Config) -> None:
    """Prepare the closing line (what ran: unit tests and notebooks, passed or failed)."""
    stats = terminalreporter.stats
    reports = [r for key in ("passed", "failed", "error") for r in stats.get(key, [])
               if getattr(r, "when", "call") == "call" or key == "error"]
    nb_cells = [r for r in reports if r.nodeid.split("::")[0].endswith(".ipynb")]
    notebooks = {r.nodeid.split("::")[0] for r in nb_cells}
    units = len(reports) - len(nb_cells)
    failed = len(stats.get("failed", [])) + len(stats.get("error", []))
    verdict = "ALL PASSED" if exitstatus == 0 else f"FAILED ({failed} failing, exit status {exitstatus})"
    if exitstatus == pytest.ExitCode.NO_TESTS_COLLECTED:
        verdict = "FAILED: no test ran"
    config.stash[_CLOSING] = (
        f"tsmask_lite: {verdict}: {units} unit tests, {len(notebooks)} notebook(s) ({len(nb_cells)} cells)",
        exitstatus == 0,
    )


def pytest_unconfigure(config: pytest.Config) -> None:
    """Write the closing line last, after pytest's own summary."""
    reporter = config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None and _CLOSING in config.stash:
        line, ok = config.stash[_CLOSING]
        reporter.write_line(line, bold=True, green=ok, red=not ok)
