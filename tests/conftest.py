"""System components that ``pip install`` cannot bring, in one place.

A test that needs one is marked ``@pytest.mark.system("vulkan")`` (names: see SYSTEM). When
the component is missing here the test is skipped with a one-line reason naming the Debian
package to install, unless the environment sets RANGESWARM_REQUIRE_SYSTEM=1 (.ci/run does):
then it fails, so that CI never skips it silently.
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass

import pytest

REQUIRE = "RANGESWARM_REQUIRE_SYSTEM"

# Creates a Vulkan instance and counts its devices, as the viewer's wgpu would (the loader
# honours VK_ICD_FILENAMES / VK_DRIVER_FILES); exit 0 if there is one, else prints why not.
VULKAN_PROBE = r"""
import ctypes, sys
try:
    vk = ctypes.CDLL("libvulkan.so.1")
except OSError as exc:
    sys.exit(f"no Vulkan loader ({exc})")
class Info(ctypes.Structure):
    _fields_ = [("sType", ctypes.c_int), ("pNext", ctypes.c_void_p),
                ("flags", ctypes.c_uint32), ("app", ctypes.c_void_p),
                ("layers", ctypes.c_uint32), ("layer_names", ctypes.c_void_p),
                ("extensions", ctypes.c_uint32), ("extension_names", ctypes.c_void_p)]
instance, count = ctypes.c_void_p(), ctypes.c_uint32()
rc = vk.vkCreateInstance(ctypes.byref(Info(sType=1)), None, ctypes.byref(instance))
if rc != 0:
    sys.exit(f"vkCreateInstance returned {rc}")
rc = vk.vkEnumeratePhysicalDevices(instance, ctypes.byref(count), None)
vk.vkDestroyInstance(instance, None)
if rc != 0 or count.value == 0:
    sys.exit("Vulkan shows no device")
"""


def _vulkan() -> str | None:
    try:
        probe = subprocess.run([sys.executable, "-c", VULKAN_PROBE], capture_output=True,
                               text=True, timeout=120)
    except subprocess.TimeoutExpired:
        return "the Vulkan probe hung"
    return None if probe.returncode == 0 else probe.stderr.strip().splitlines()[-1]


def _netns() -> str | None:
    if shutil.which("ip") is None:
        return "no ip command"
    from netns import available  # tests/netns.py: makes and deletes a probe namespace

    why = available()
    return None if why is None else why.splitlines()[0]


def _openssl() -> str | None:
    return None if shutil.which("openssl") else "no openssl command"


def _tmpfs() -> str | None:
    """Mounts and unmounts a tiny tmpfs (the full-disk tests fill one)."""
    if shutil.which("mount") is None or shutil.which("umount") is None:
        return "no mount command"
    if os.geteuid() != 0:
        return "not root"
    import tempfile

    with tempfile.TemporaryDirectory() as where:
        made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16k", "tmpfs", where],
                              capture_output=True, text=True, timeout=60)
        if made.returncode != 0:
            return (made.stderr.strip().splitlines() or ["mount failed"])[-1]
        subprocess.run(["umount", where], capture_output=True, timeout=60)
    return None


@dataclass(frozen=True)
class Component:
    purpose: str  # what needs it
    needs: str  # what it is
    install: str  # the Debian way to get it
    probe: Callable[[], str | None]  # None when present, else why not


SYSTEM = {
    "vulkan": Component("headless Rerun viewer", "a Vulkan driver",
                        "apt-get install mesa-vulkan-drivers libvulkan1", _vulkan),
    "netns": Component("network namespaces", "root and iproute2",
                       "run as root; apt-get install iproute2", _netns),
    "openssl": Component("--tls certificates", "the openssl command",
                         "apt-get install openssl", _openssl),
    "tmpfs": Component("full-disk tests on a small tmpfs", "root and the mount command",
                       "run as root; apt-get install mount", _tmpfs),
}


@functools.cache
def missing(name: str) -> str | None:
    """Why system component ``name`` is missing here (one line), or None if present."""
    c = SYSTEM[name]
    why = c.probe()
    return None if why is None else f"needs {c.needs} ({c.purpose}; {why}): {c.install}"


def need(name: str) -> None:
    """Skip the running test if component ``name`` is missing (fail if REQUIRE=1)."""
    why = missing(name)
    if why is None:
        return
    if os.environ.get(REQUIRE) == "1":
        pytest.fail(f"{why} ({REQUIRE}=1: required here)", pytrace=False)
    pytest.skip(why)


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", f"system(*names): needs system components {sorted(SYSTEM)} (skipped when "
        f"missing unless {REQUIRE}=1)")


def pytest_runtest_setup(item: pytest.Item) -> None:
    for mark in item.iter_markers("system"):
        for name in mark.args:
            need(name)
