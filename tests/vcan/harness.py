"""A real ``vcan0`` for tests on a host kernel without SocketCAN.

The host kernel here (and in many CI runners, containers and WSL2) has no CAN support, so a stock Debian
kernel is booted under QEMU (TCG: software emulation, no KVM needed) with the host's root file system shared
read-only over 9p. Inside, the project and its virtual environment are used from the host's disk at the same
paths, ``vcan0`` is up, and a shell script runs in the host root. Writes inside the VM land in RAM (an
overlay on top of the read-only host root), except in ``out_dir``, which is shared writable so results come
back to the host.

Public API: :func:`prepare`, :func:`run_in_vm`, :func:`run_native`, :func:`host_has_vcan0`.
"""

from __future__ import annotations

import contextlib
import hashlib
import lzma
import os
import platform
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]

# Debian packages the harness runs on the host: QEMU, the initramfs tools, candump (used inside the VM from
# the host root) and kmod (depmod/modprobe resolve the module load order from the kernel package).
HOST_PACKAGES = ("qemu-system-x86", "busybox-static", "cpio", "can-utils", "kmod")
KERNEL_META_PACKAGE = "linux-image-amd64"

# What the VM must load: PCI virtio transport and 9p for the shared folders, overlayfs for a writable root,
# and the CAN stack with vcan. modprobe works out the dependencies and their order.
MODULES = ("virtio_pci", "9pnet_virtio", "9p", "overlay", "can_raw", "can_bcm", "vcan")

IMAGE_FORMAT = 1  # bump when the way the initramfs is built changes, so cached images are rebuilt
VM_MEMORY_MIB = 2048
VM_CPUS = 2
NINEP_OPTS = "trans=virtio,version=9p2000.L,msize=262144"

# Where the per-run control folder (boot script, job script, stdout, stderr, rc) appears inside the VM.
VM_CTL_DIR = "/run/vcan-harness"
VM_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"

# The initramfs /init stays tiny and fixed, so the cached image rarely goes stale: it loads the modules,
# mounts the control folder and hands over to the boot script the host writes for each run.
INIT_SCRIPT = f"""#!/bin/busybox sh
/bin/busybox --install -s /bin
mkdir -p /proc /sys /dev /ctl
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
for m in $(cat /modules/order); do
    insmod "/modules/$m" || echo "vcan-harness: insmod $m failed"
done
if mount -t 9p -o {NINEP_OPTS} ctl /ctl && [ -f /ctl/boot.sh ]; then
    sh /ctl/boot.sh
else
    echo "vcan-harness: control folder not found"
fi
sync
poweroff -f
"""

# Runs in the initramfs for each run: overlay root, shared folders, vcan0, then the job in the host root.
BOOT_SCRIPT = """set -u
fail() {{ echo "vcan-harness: $*"; exit 1; }}
mkdir -p /lower /rw /newroot
mount -t 9p -o {ninep},cache=loose,ro hostroot /lower || fail "cannot mount the host root"
mount -t tmpfs -o mode=0755 rw /rw || fail "cannot mount tmpfs"
mkdir -p /rw/upper /rw/work
mount -t overlay -o lowerdir=/lower,upperdir=/rw/upper,workdir=/rw/work overlay /newroot \\
    || fail "cannot mount the overlay root"
mount -t proc proc /newroot/proc
mount -t sysfs sys /newroot/sys
mount -t devtmpfs dev /newroot/dev
mkdir -p /newroot/dev/pts /newroot/dev/shm
mount -t devpts devpts /newroot/dev/pts
mount -t tmpfs shm /newroot/dev/shm
mkdir -p /newroot{ctl} && mount --bind /ctl /newroot{ctl} || fail "cannot bind the control folder"
mkdir -p /newroot{out} && mount -t 9p -o {ninep} out /newroot{out} || fail "cannot mount out_dir"
ip link add dev vcan0 type vcan && ip link set up vcan0 || fail "cannot bring up vcan0"
cat /proc/uptime > /ctl/ready
chroot /newroot /bin/sh {ctl}/job.sh
echo $? > /ctl/rc.part && mv /ctl/rc.part /ctl/rc
"""


class HarnessUnavailable(RuntimeError):
    """The VM cannot be prepared on this host (missing packages, not root, not Debian, no network)."""


class VmError(RuntimeError):
    """The VM did not come up, did not finish in time, or stopped before the script finished."""


@dataclass(frozen=True)
class VmImage:
    """A bootable kernel plus the harness initramfs, cached per kernel package."""

    kernel_version: str
    kernel: Path
    initrd: Path


@dataclass(frozen=True)
class VmResult:
    """What a script run produced. ``boot_s`` is the guest uptime when the script started."""

    rc: int
    stdout: str
    stderr: str
    console: str
    elapsed_s: float
    boot_s: float


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/canhil-vcan`` or ``~/.cache/canhil-vcan``: outside the repository, kept."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "canhil-vcan"


def host_has_vcan0() -> bool:
    """True when this host itself has SocketCAN and a ``vcan0``, so tests can run natively."""
    af_can = getattr(socket, "AF_CAN", None)
    if af_can is None:
        return False
    try:
        socket.socket(af_can, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        return False
    return Path("/sys/class/net/vcan0").exists()


# --- preparing the image ---------------------------------------------------------------------------------


def _is_root() -> bool:
    return os.geteuid() == 0


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, check=False, **kw)


def _missing_packages() -> list[str]:
    if shutil.which("dpkg-query") is None:
        raise HarnessUnavailable("not a Debian-based host (no dpkg-query)")
    missing = []
    for pkg in HOST_PACKAGES:
        status = _run(["dpkg-query", "-W", "-f=${db:Status-Status}", pkg]).stdout.strip()
        if status != "installed":
            missing.append(pkg)
    return missing


class _Apt:
    """apt-get/apt-cache calls that refresh the package lists once if a call fails (a fresh machine may have
    none, or stale ones naming a superseded kernel)."""

    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    wait_for_lock = ["-o", "DPkg::Lock::Timeout=300"]  # another apt run may hold the lock for a while

    def __init__(self) -> None:
        self.refreshed = False

    def refresh_once(self) -> bool:
        """``apt-get update`` if root and not done yet; True if it ran now."""
        if self.refreshed or not _is_root():
            return False
        self.refreshed = True
        update = _run(["apt-get", *self.wait_for_lock, "update"], env=self.env)
        if update.returncode != 0:
            raise HarnessUnavailable(f"apt-get update failed: {_tail(update.stderr, 3)}")
        return True

    def call(self, cmd: list[str], what: str, cwd: Path | None = None) -> str:
        res = _run(cmd, cwd=cwd, env=self.env)
        if res.returncode != 0 and self.refresh_once():
            res = _run(cmd, cwd=cwd, env=self.env)
        if res.returncode != 0:
            raise HarnessUnavailable(f"{what} failed ({' '.join(cmd)}): {_tail(res.stderr, 3)}")
        return res.stdout


def _ensure_packages(apt: _Apt) -> None:
    missing = _missing_packages()
    if not missing:
        return
    if not _is_root():
        raise HarnessUnavailable(
            f"missing Debian packages {' '.join(missing)}; install them as root (apt-get install -y ...)"
        )
    cmd = ["apt-get", *apt.wait_for_lock, "install", "-y", "--no-install-recommends", *missing]
    apt.call(cmd, "installing packages")


def _kernel_package(apt: _Apt) -> str:
    """The exact current kernel image package, from the meta-package's dependency (never a glob: that would
    fetch every flavour)."""
    out = apt.call(["apt-cache", "depends", KERNEL_META_PACKAGE], "apt-cache depends")
    for line in out.splitlines():
        key, _, value = line.strip().partition(":")
        if key == "Depends" and value.strip().startswith("linux-image-"):
            return value.strip()
    raise HarnessUnavailable(f"{KERNEL_META_PACKAGE} names no kernel image package")


def _module_files(root: Path, kernel_version: str) -> list[Path]:
    """The .ko files for MODULES plus their dependencies, in load order (kmod reads modules.dep)."""
    res = _run(["depmod", "-b", str(root), kernel_version])
    if res.returncode != 0:
        raise HarnessUnavailable(f"depmod failed: {_tail(res.stderr, 3)}")
    ordered: list[Path] = []
    for name in MODULES:
        res = _run(["modprobe", "-d", str(root), "-S", kernel_version, "--show-depends", name])
        if res.returncode != 0:
            raise HarnessUnavailable(f"kernel {kernel_version} has no module {name}: {_tail(res.stderr, 2)}")
        for line in res.stdout.splitlines():
            parts = line.split()
            if parts[:1] == ["insmod"] and Path(parts[1]) not in ordered:
                ordered.append(Path(parts[1]))
    return ordered


def _copy_module(ko: Path, dest: Path) -> str:
    """Copy one module uncompressed and return its name: busybox insmod may not read compressed modules,
    and newer Debian kernels ship them as .ko.xz."""
    if ko.name.endswith(".ko"):
        shutil.copy2(ko, dest / ko.name)
        return ko.name
    if ko.name.endswith(".ko.xz"):
        (dest / ko.stem).write_bytes(lzma.decompress(ko.read_bytes()))
        return ko.stem
    raise HarnessUnavailable(f"module {ko.name}: compression not supported by the harness")


def _build_initramfs(extracted: Path, kernel_version: str, dest: Path) -> None:
    """busybox + the modules + /init, as an uncompressed newc cpio (no decompression under TCG)."""
    staging = dest.parent / "initramfs"
    (staging / "bin").mkdir(parents=True)
    (staging / "modules").mkdir()
    shutil.copy2("/bin/busybox", staging / "bin" / "busybox")
    order = [_copy_module(ko, staging / "modules") for ko in _module_files(extracted, kernel_version)]
    (staging / "modules" / "order").write_text("\n".join(order) + "\n")
    init = staging / "init"
    init.write_text(INIT_SCRIPT)
    init.chmod(0o755)
    names = sorted(str(p.relative_to(staging)) for p in staging.rglob("*"))
    with dest.open("wb") as out:
        res = subprocess.run(
            ["cpio", "-o", "-H", "newc", "--quiet"],
            input="\n".join(names).encode(), stdout=out, stderr=subprocess.PIPE, cwd=staging, check=False,
        )
    if res.returncode != 0:
        raise HarnessUnavailable(f"cpio failed: {res.stderr.decode(errors='replace').strip()}")
    shutil.rmtree(staging)


def prepare(cache_dir: Path | None = None) -> VmImage:
    """Make sure the host packages, the kernel and the initramfs are there; build them once per kernel.

    Installs missing host packages when running as root, otherwise raises :class:`HarnessUnavailable`.
    """
    if platform.system() != "Linux" or platform.machine() != "x86_64":
        raise HarnessUnavailable(f"needs an x86_64 Linux host, not {platform.system()} {platform.machine()}")
    apt = _Apt()
    _ensure_packages(apt)
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    # What goes into the initramfs is part of the key, so a change to it rebuilds the image.
    key = hashlib.sha256(f"{IMAGE_FORMAT} {INIT_SCRIPT} {MODULES}".encode()).hexdigest()[:10]
    package = _kernel_package(apt)
    # A new image is fetched with fresh package lists: stale ones may name a kernel the mirror has dropped.
    if not (cache / f"{package}-{key}" / "image.txt").exists() and apt.refresh_once():
        package = _kernel_package(apt)
    final = cache / f"{package}-{key}"
    if not (final / "image.txt").exists():
        cache.mkdir(parents=True, exist_ok=True)
        _build_image(apt, package, final)
    kernel_version, kernel_name = (final / "image.txt").read_text().split()
    return VmImage(kernel_version, final / kernel_name, final / "initrd.cpio")


def _build_image(apt: _Apt, package: str, final: Path) -> None:
    """Download and extract the kernel package and build the initramfs in a scratch folder, then move it
    into place in one rename so a half-built image is never used (and parallel builds do not collide)."""
    work = Path(tempfile.mkdtemp(prefix=".build-", dir=final.parent))
    try:
        apt.call(["apt-get", "download", package], "apt-get download", cwd=work)
        debs = list(work.glob("*.deb"))
        if len(debs) != 1:
            raise HarnessUnavailable(f"apt-get download {package} gave {len(debs)} .deb files")
        extracted = work / "pkg"
        res = _run(["dpkg", "-x", str(debs[0]), str(extracted)])
        if res.returncode != 0:
            raise HarnessUnavailable(f"dpkg -x failed: {_tail(res.stderr, 3)}")
        (kernel_version,) = [p.name for p in (extracted / "lib" / "modules").iterdir()]
        out = work / "image"
        out.mkdir()
        kernel_name = f"vmlinuz-{kernel_version}"
        shutil.copy2(extracted / "boot" / kernel_name, out / kernel_name)
        _build_initramfs(extracted, kernel_version, out / "initrd.cpio")
        (out / "image.txt").write_text(f"{kernel_version} {kernel_name}\n")
        try:
            out.rename(final)
        except OSError:
            if not (final / "image.txt").exists():
                raise
    finally:
        shutil.rmtree(work, ignore_errors=True)


# --- running a script ------------------------------------------------------------------------------------


def _tail(text: str, lines: int = 30) -> str:
    return "\n".join(text.strip().splitlines()[-lines:])


def _read(path: Path) -> str:
    return path.read_text(errors="replace") if path.exists() else ""


def _script_env(out_dir: Path, env: dict[str, str] | None) -> dict[str, str]:
    """The script's environment: PATH with this test run's python's folder first (so ``python`` and the
    ``canhil`` console script are the virtual environment's), ``$OUT`` (out_dir), ``$PYTHON`` (this test
    run's python), and no bytecode writes (the VM's writes go to RAM; caching bytecode there is no use)."""
    base = {
        "PATH": f"{Path(sys.executable).parent}:{VM_PATH}",
        "HOME": str(Path.home()),
        "LANG": "C.UTF-8",
        "PYTHONDONTWRITEBYTECODE": "1",
        "PYTHONUNBUFFERED": "1",
        "OUT": str(out_dir),
        "PYTHON": sys.executable,
        "REPO": str(REPO_ROOT),
    }
    return {**base, **(env or {})}


def _job_script(ctl: str, out_dir: Path, env: dict[str, str] | None) -> str:
    exports = "".join(f"export {k}={shlex.quote(v)}\n" for k, v in _script_env(out_dir, env).items())
    return (
        f"{exports}mkdir -p \"$HOME\" /tmp\ncd {shlex.quote(str(REPO_ROOT))} || exit 125\n"
        f"exec /bin/sh {ctl}/script.sh >{ctl}/stdout 2>{ctl}/stderr </dev/null\n"
    )


def _check_out_dir(out_dir: Path) -> Path:
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    # The path goes into a shell script and QEMU's comma-separated options.
    if any(c in str(out_dir) for c in ",'\"\\\n") or " " in str(out_dir):
        raise ValueError(f"out_dir {out_dir}: no spaces, commas, quotes or backslashes, please")
    return out_dir


def _qemu_command(image: VmImage, ctl: Path, out_dir: Path) -> list[str]:
    # The host root keeps its real owners and modes; the writable shares use "none" so a non-root QEMU
    # can still create files there (passthrough would fail to chown them to the guest's root).
    shares = [
        ("hostroot", "/", "passthrough,readonly=on"),
        ("ctl", str(ctl), "none"),
        ("out", str(out_dir), "none"),
    ]
    cmd = [
        "qemu-system-x86_64", "-accel", "tcg", "-cpu", "max", "-m", str(VM_MEMORY_MIB), "-smp", str(VM_CPUS),
        "-nodefaults", "-no-user-config", "-display", "none", "-no-reboot", "-net", "none",
        "-serial", f"file:{ctl / 'console.log'}",
        "-kernel", str(image.kernel), "-initrd", str(image.initrd),
        "-append", "console=ttyS0 panic=-1 edd=off quiet",
    ]
    for i, (tag, path, model) in enumerate(shares):
        cmd += [
            "-fsdev", f"local,id=fs{i},path={path},security_model={model},multidevs=remap",
            "-device", f"virtio-9p-pci,fsdev=fs{i},mount_tag={tag}",
        ]
    return cmd


def run_in_vm(
    image: VmImage, script: str, *, timeout_s: float, out_dir: Path, env: dict[str, str] | None = None
) -> VmResult:
    """Boot the VM, run ``script`` with /bin/sh in the host root (cwd = repository root, ``vcan0`` up),
    power off and return what it did.

    ``out_dir`` is writable at the same path inside the VM (also as ``$OUT``); everything else written in the
    VM is lost at power-off. Background jobs are fine (``candump -L vcan0 > $OUT/log & pid=$!; ...; kill
    $pid``); whatever still runs when the script exits is ended by the power-off. ``timeout_s`` covers the
    boot too: QEMU is killed when it runs out, and :class:`VmError` says whether the VM came up.
    """
    out_dir = _check_out_dir(out_dir)
    with tempfile.TemporaryDirectory(prefix="vcan-ctl-") as tmp:
        ctl = Path(tmp)
        (ctl / "script.sh").write_text(script)
        (ctl / "job.sh").write_text(_job_script(VM_CTL_DIR, out_dir, env))
        (ctl / "boot.sh").write_text(BOOT_SCRIPT.format(ninep=NINEP_OPTS, ctl=VM_CTL_DIR, out=out_dir))
        start = time.monotonic()
        with (ctl / "qemu.log").open("w") as qemu_log:
            proc = subprocess.Popen(
                _qemu_command(image, ctl, out_dir), stdin=subprocess.DEVNULL, stdout=qemu_log, stderr=qemu_log
            )
            try:
                proc.wait(timeout=timeout_s)
                timed_out = False
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                timed_out = True
        return _collect(ctl, timeout_s if timed_out else None, proc.returncode, time.monotonic() - start)


def _script_error(why: str, stdout: str, stderr: str, console: str = "") -> VmError:
    text = f"script {why}; stdout tail:\n{_tail(stdout, 15)}\nstderr tail:\n{_tail(stderr, 15)}"
    return VmError(text + (f"\nconsole tail:\n{_tail(console, 15)}" if console else ""))


def _collect(ctl: Path, timed_out_after: float | None, qemu_rc: int, elapsed: float) -> VmResult:
    """Read the run's results from the control folder, or say why there are none."""
    console = _read(ctl / "console.log") + _read(ctl / "qemu.log")
    stdout, stderr = _read(ctl / "stdout"), _read(ctl / "stderr")
    if not (ctl / "ready").exists():
        if timed_out_after:
            why = f"did not come up within {timed_out_after:g} s"
        else:
            why = f"stopped (QEMU rc {qemu_rc})"
        raise VmError(f"VM {why} before running the script; console tail:\n{_tail(console)}")
    if timed_out_after or not (ctl / "rc").exists():
        why = f"did not finish within {timed_out_after:g} s" if timed_out_after else "stopped before the end"
        raise _script_error(why, stdout, stderr, console)
    boot_s = float(_read(ctl / "ready").split()[0])
    return VmResult(int(_read(ctl / "rc")), stdout, stderr, console, elapsed, boot_s)


def run_native(
    script: str, *, timeout_s: float, out_dir: Path, env: dict[str, str] | None = None
) -> VmResult:
    """Run ``script`` like :func:`run_in_vm` does, but on this host (for a host that has ``vcan0`` itself).

    Same environment, cwd and ``$OUT``; background jobs still running when the script exits are ended,
    as the VM's power-off would end them.
    """
    out_dir = _check_out_dir(out_dir)
    with tempfile.TemporaryDirectory(prefix="vcan-native-") as tmp:
        # Files, not pipes: a background job holding a pipe open would keep us waiting past the script's end.
        out_path, err_path = Path(tmp) / "stdout", Path(tmp) / "stderr"
        start = time.monotonic()
        with out_path.open("w") as out, err_path.open("w") as err:
            proc = subprocess.Popen(
                ["/bin/sh", "-c", script], cwd=REPO_ROOT, env=_script_env(out_dir, env),
                stdin=subprocess.DEVNULL, stdout=out, stderr=err, start_new_session=True,
            )
            timed_out = False
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                timed_out = True
            finally:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        elapsed = time.monotonic() - start
        stdout, stderr = _read(out_path), _read(err_path)
    if timed_out:
        raise _script_error(f"did not finish within {timeout_s:g} s", stdout, stderr)
    return VmResult(proc.returncode, stdout, stderr, "", elapsed, 0.0)
