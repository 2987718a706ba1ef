"""Tests needing a system component that pip cannot bring (conftest.py's SYSTEM) skip with a
one-line reason naming the Debian package, and fail instead when RANGESWARM_REQUIRE_SYSTEM=1.
The components are hidden from a child pytest by its environment only (no driver pointed
to, an empty PATH), nothing is uninstalled."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from conftest import REQUIRE

ROOT = Path(__file__).resolve().parents[1]
VIEWER = "tests/test_viz_viewer.py::test_viewer_screenshot_shows_the_swarm"
NO_VULKAN = {"VK_ICD_FILENAMES": os.devnull, "VK_DRIVER_FILES": os.devnull}


def child_pytest(*tests: str, **env: str) -> subprocess.CompletedProcess[str]:
    base = {k: v for k, v in os.environ.items() if k != REQUIRE}
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider",
                           *tests], cwd=ROOT, env=base | env, capture_output=True, text=True,
                          timeout=240)


def test_without_a_vulkan_driver_the_viewer_tests_skip_naming_the_packages() -> None:
    out = child_pytest(VIEWER, **NO_VULKAN)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 skipped" in out.stdout
    reason = [line for line in out.stdout.splitlines() if line.startswith("SKIPPED")]
    assert len(reason) == 1 and "needs a Vulkan driver" in reason[0]
    assert reason[0].endswith("apt-get install mesa-vulkan-drivers libvulkan1")


def test_required_components_fail_instead_of_skipping() -> None:
    out = child_pytest(VIEWER, **NO_VULKAN, **{REQUIRE: "1"})
    assert out.returncode == 1, out.stdout + out.stderr
    assert "1 error" in out.stdout and "skipped" not in out.stdout
    assert f"{REQUIRE}=1: required here" in out.stdout


def test_without_ip_and_openssl_their_tests_skip_naming_the_packages(tmp_path: Path) -> None:
    out = child_pytest("tests/test_netns.py::test_no_router_no_connection",
                       "tests/test_auth.py::test_tls_endpoint_trusts_only_the_run_ca",
                       PATH=str(tmp_path))
    assert out.returncode == 0, out.stdout + out.stderr
    assert "2 skipped" in out.stdout
    assert "apt-get install iproute2" in out.stdout and "apt-get install openssl" in out.stdout
