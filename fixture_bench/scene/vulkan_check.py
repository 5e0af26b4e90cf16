"""Check that SAPIEN finds a Vulkan device it supports, in a child process, and say so in one sentence.

SAPIEN needs a Vulkan device even for state-only simulation (its URDF loader creates render materials).
Without a GPU, Mesa's lavapipe >= 24.3 works; Debian bookworm's Mesa 22.3 is rejected ("Failed to find a
supported physical device"). The probe runs in a subprocess because a failed device search can abort the
interpreter from C++ rather than raise.

    python -m fixture_bench.scene.vulkan_check      # exit 0 and the device name, or exit 3 and one sentence
"""

from __future__ import annotations

import subprocess
import sys

_PROBE = """
import sapien
system = sapien.render.RenderSystem()
print(system.device.name)
"""

NO_DEVICE = (
    "fixture-bench: no Vulkan device that SAPIEN supports was found; a GPU driver, or Mesa lavapipe >= 24.3 "
    "(on Debian bookworm: apt-get install -t bookworm-backports mesa-vulkan-drivers), is needed even for "
    "state-only simulation."
)


def probe(timeout_s: float = 120.0) -> tuple[bool, str]:
    """Return (ok, device name or SAPIEN's own error text)."""
    try:
        out = subprocess.run(
            [sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=timeout_s
        )
    except subprocess.TimeoutExpired:
        return False, f"the Vulkan probe did not finish within {timeout_s:.0f} s"
    if out.returncode == 0 and out.stdout.strip():
        return True, out.stdout.strip().splitlines()[-1]
    tail = (out.stderr or out.stdout).strip().splitlines()
    return False, tail[-1] if tail else f"probe exited with status {out.returncode}"


def main() -> int:
    ok, detail = probe()
    if ok:
        print(f"fixture-bench: Vulkan device OK ({detail})")
        return 0
    print(NO_DEVICE, file=sys.stderr)
    print(f"  (SAPIEN said: {detail})", file=sys.stderr)
    return 3


if __name__ == "__main__":
    raise SystemExit(main())
