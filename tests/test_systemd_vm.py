"""systemd/gpsguard.service as shipped, hardening included, under real systemd: a VM booted
with systemd as PID 1 (virtme-ng ``--systemd`` over qemu, the host's kernel, a small Debian
root from scripts/systemd-vm-rootfs), vcan as ``can0`` and a pty as ``/dev/ttyACM0``, the
sample config. Inside the VM tests/vm/systemd-checks installs gpsguard by README's "Install on
a gateway" (its build block runs here, on a copy of the checkout), then exercises the unit and
records what it saw; each test below judges one part of that record. One boot serves them
all. In CI it must run and pass; elsewhere, without the VM's prerequisites, it skips with one
line naming what is missing.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
CHECKS = REPO / "tests" / "vm" / "systemd-checks"
ROOTFS = REPO / "runs" / "systemd-vm" / "rootfs"
GUEST_OUT = "/mnt/out"
"""The folder in the VM's root (an image made per run) that holds its inputs and what it
records: virtme-ng's shared folders are mounted only by its console shell, which a boot into
systemd.run= never starts."""
VM_TIMEOUT_S = 2400
ALLOWED_WRITES = ("/var/lib/gpsguard/", "/var/log/gpsguard/", "/tmp/systemd-private-",
                  "/var/tmp/systemd-private-")
"""Where the service may leave files: its state and log folders, its PrivateTmp."""
WRITABLE_IN_SANDBOX = {"/var/lib/gpsguard", "/var/log/gpsguard", "/tmp", "/var/tmp"}
"""What the service's user may write inside its namespace (/tmp, /var/tmp: its PrivateTmp)."""
STATUS_LINE = re.compile(r'Status: "(ok|gps_unavailable|can_stale|spoofing: [^";]+)[:;] '
                         r'profile hdd-like \(auto\)"')
"""The shipped config's ``profile = "auto"`` names its choice: the replayed drive is an RTK
receiver's (GGA quality 4), so hdd-like."""


@dataclass(frozen=True)
class VmRun:
    out: Path
    facts: dict[str, str]

    def text(self, name: str) -> str:
        path = self.out / name
        return path.read_text(errors="replace") if path.exists() else f"({name} missing)"

    def explain(self) -> str:
        """What the VM said, for a failing assertion."""
        return "\n".join(f"--- {name}\n{self.text(name)[-3000:]}" for name in
                         ("checks.log", "install.log", "status.txt", "journal.txt", "replay.log"))


def readme_block(name: str) -> str:
    """The shell block after ``<!-- install:NAME -->`` in README.md."""
    text = (REPO / "README.md").read_text()
    found = re.search(rf"<!-- install:{name} -->\n```sh\n(.*?)```", text, re.S)
    assert found is not None, f"README.md has no install:{name} block"
    return found.group(1)


def missing_prerequisites() -> list[str]:
    missing = []
    if shutil.which("qemu-system-x86_64") is None:
        missing.append("qemu-system-x86 (apt)")
    if not (Path(sys.executable).parent / "vng").exists():
        missing.append("virtme-ng (pip, in the dev extra)")
    if shutil.which("debootstrap") is None and not (ROOTFS / ".complete").exists():
        missing.append("debootstrap (apt)")
    if shutil.which("candump") is None:
        missing.append("can-utils (apt)")
    if not kernels():
        missing.append("a kernel image in /boot (apt: linux-image-amd64)")
    return missing


def kernels() -> list[Path]:
    return sorted(Path("/boot").glob("vmlinuz-*"))


def copy_of_checkout(dest: Path) -> Path:
    """The checkout as an integrator has it after ``make install`` (its .venv shared)."""
    ignore = shutil.ignore_patterns(".git", ".venv", "runs", "build", "*.egg-info", "__pycache__",
                                    ".*_cache", ".hypothesis", "wheels")
    shutil.copytree(REPO, dest, ignore=ignore, symlinks=True)
    (dest / ".venv").symlink_to(REPO / ".venv" if (REPO / ".venv").exists()
                                else Path(sys.executable).parent.parent)
    return dest


def prepare(out: Path, root: Path) -> None:
    """The gateway's files, the replayer's, a drive, and the VM's root (a copy: booted rw)."""
    made = subprocess.run([str(REPO / "scripts" / "systemd-vm-rootfs"), str(ROOTFS),
                           str(kernels()[-1])], capture_output=True, text=True, timeout=1800)
    assert made.returncode == 0, made.stdout + made.stderr
    copied = subprocess.run(["cp", "-a", f"{ROOTFS}/.", str(root)], capture_output=True,
                            text=True, timeout=600)
    assert copied.returncode == 0, copied.stderr
    checkout = copy_of_checkout(out / "checkout")
    built = subprocess.run(["bash", "-ex", "-c", readme_block("build")], cwd=checkout,
                           capture_output=True, text=True, timeout=900)
    assert built.returncode == 0, built.stdout + built.stderr
    gateway = out / "gateway"
    gateway.mkdir(parents=True)
    shutil.move(checkout / "wheels", gateway / "wheels")
    shutil.copytree(REPO / "systemd", gateway / "systemd")
    shutil.rmtree(checkout)
    (out / "gateway.sh").write_text(readme_block("gateway"))
    replayer = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-index",
                               "--find-links", str(gateway / "wheels"), "--target",
                               str(out / "replayer"), "gpsguard"],
                              capture_output=True, text=True, timeout=600)
    assert replayer.returncode == 0, replayer.stdout + replayer.stderr
    shutil.copy2(CHECKS, out / CHECKS.name)
    synth = subprocess.run([sys.executable, "-m", "gpsguard", "synth", "--out", str(out / "drives"),
                            "--sessions", "1", "--minutes", "3", "--seed", "11", "--quiet"],
                           capture_output=True, text=True, timeout=600)
    assert synth.returncode == 0, synth.stdout + synth.stderr
    (out / "drives" / "hdd-like-s11-000").rename(out / "drive")
    # systemd.run= takes one word here: the kernel command line passes through a shell in vng
    run = out / "run.sh"
    run.write_text("#!/bin/sh\nexec " + shlex.join([f"{GUEST_OUT}/{CHECKS.name}", GUEST_OUT]) + "\n")
    run.chmod(0o755)


def disk_image(root: Path, image: Path) -> None:
    """The VM's root as an ext4 image: 9p, the alternative, makes every Python start in the
    emulated VM take minutes."""
    made = subprocess.run(["mke2fs", "-q", "-t", "ext4", "-d", str(root), str(image), "4G"],
                          capture_output=True, text=True, timeout=600)
    assert made.returncode == 0, made.stdout + made.stderr
    shutil.rmtree(root)


def boot(image: Path, log_path: Path) -> None:
    append = (f"systemd.run={GUEST_OUT}/run.sh systemd.run_success_action=poweroff "
              "systemd.run_failure_action=poweroff panic=-1")
    command = [str(Path(sys.executable).parent / "vng"), "--run", str(kernels()[-1]), "--systemd",
               "--root-disk", str(image), "--root-fstype", "ext4", "--rw", "--disable-kvm",
               "--cpus", "2", "--memory", "2G", "--append", append, "--qemu-opts=-no-reboot"]
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}")
    with log_path.open("wb") as log:
        vm = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=log, stderr=log, env=env,
                              start_new_session=True)
        try:
            vm.wait(timeout=VM_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            os.killpg(vm.pid, signal.SIGKILL)
            vm.wait()


def recorded(image: Path, dest: Path) -> Path:
    """What the VM left in GUEST_OUT, copied out of its image."""
    done = subprocess.run(["debugfs", "-R", f"rdump {GUEST_OUT} {dest}", str(image)],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return dest / Path(GUEST_OUT).name


@pytest.fixture(scope="module")
def vm(tmp_path_factory: pytest.TempPathFactory) -> VmRun:
    missing = missing_prerequisites()
    if missing:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI must boot the systemd VM: missing {', '.join(missing)}")
        pytest.skip(f"no systemd VM here: missing {', '.join(missing)}")
    work = tmp_path_factory.mktemp("systemd-vm")
    root = work / "root"
    root.mkdir()
    prepare(root / GUEST_OUT.lstrip("/"), root)
    disk_image(root, work / "root.img")
    boot(work / "root.img", work / "vm.log")
    out = recorded(work / "root.img", work)
    (work / "root.img").unlink()
    facts_file = out / "facts"
    facts = dict(line.split("=", 1) for line in facts_file.read_text().splitlines()
                 if "=" in line) if facts_file.exists() else {}
    run = VmRun(out, facts)
    assert facts.get("done") == "1", ("the VM did not finish its checks\n" + run.explain()
                                      + "\n--- vm.log\n" + (work / "vm.log").read_text(
                                          errors="replace")[-4000:])
    return run


@pytest.mark.slow
def test_readme_install_on_a_gateway_brings_the_service_up(vm: VmRun) -> None:
    assert vm.facts["can0_up"] == "0", vm.explain()
    assert vm.facts["install_rc"] == "0", vm.explain()
    assert vm.facts["is_active"] == "active", vm.explain()
    assert vm.facts["user"] == "gpsguard", vm.explain()


@pytest.mark.slow
def test_systemctl_status_shows_the_status_text(vm: VmRun) -> None:
    assert STATUS_LINE.search(vm.text("status.txt")), vm.text("status.txt")


@pytest.mark.slow
def test_the_sandbox_allows_can_and_the_serial_port(vm: VmRun) -> None:
    assert vm.facts["status_frames"] == "3", vm.explain()
    assert int(vm.facts["serial_open"]) >= 1, vm.explain()


@pytest.mark.slow
def test_nothing_is_written_outside_its_folders(vm: VmRun) -> None:
    writable = {key.removeprefix("writable:") for key, value in vm.facts.items()
                if key.startswith("writable:") and value == "yes"}
    assert writable == WRITABLE_IN_SANDBOX, vm.explain()
    # the state file comes only after save_interval_s, so an empty list is allowed
    written = vm.text("written.txt").split()
    assert all(path.startswith(ALLOWED_WRITES) for path in written), written


@pytest.mark.slow
def test_a_hung_main_loop_is_killed_by_the_watchdog_and_restarted(vm: VmRun) -> None:
    assert vm.facts["restarted_after_stop"] == "0", vm.explain()
    assert int(vm.facts["restarts_after_stop"]) >= 1, vm.explain()
    assert int(vm.facts["watchdog_timeouts"]) >= 1, vm.text("journal.txt")


@pytest.mark.slow
def test_a_config_error_exits_78_and_is_not_restarted(vm: VmRun) -> None:
    assert vm.facts["failed_on_bad_config"] == "0", vm.explain()
    assert vm.facts["bad_config_exit"] == "78", vm.explain()
    assert vm.facts["state_after_wait"] == "failed", vm.explain()
    assert vm.facts["restarts_after_bad_config"] == "0", vm.explain()
