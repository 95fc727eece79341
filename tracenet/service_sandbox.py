"""What the systemd unit's sandbox lets the service see and write, read from the unit file itself.

`tracenet run --check` warns about runtime.toml paths the service could not reach, and
`tracenet install-service` about a venv it could not start; both read the directives
(ProtectHome=, PrivateTmp=, ProtectSystem=, StateDirectory=, LogsDirectory=, ReadWritePaths=)
from the unit, so a changed unit changes the warnings with it.  Only the directives our unit
uses are modelled; what this does not model it does not warn about.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

UNIT_NAME = "tracenet-runtime.service"
SOURCE_UNIT = Path(__file__).resolve().parents[1] / "systemd" / UNIT_NAME
INSTALLED_UNIT = Path("/etc/systemd/system") / UNIT_NAME
HOME_PLACES = ("/home", "/root", "/run/user")   # what ProtectHome= covers (systemd.exec(5))
TMP_PLACES = ("/tmp", "/var/tmp")               # what PrivateTmp= replaces


@dataclass(frozen=True)
class Sandbox:
    hidden: tuple = ()          # empty or absent for the service (ProtectHome=yes|tmpfs)
    private: tuple = ()         # the service's own empty copy, gone when it stops (PrivateTmp=yes)
    read_only_home: bool = False
    writable: tuple | None = None  # ProtectSystem=strict: only these (None: not strict)
    can_devices: tuple = ()     # network interfaces the unit waits for (Wants=/After= sys-subsystem-net-devices-X.device)


def under(path: str, places) -> str:
    """The first of `places` that `path` lies in (or is), else ""."""
    return next((p for p in places if path == p or path.startswith(p.rstrip("/") + "/")), "")


def read_sandbox(text: str) -> Sandbox:
    values: dict[str, list[str]] = {}
    waits: list[str] = []
    section = ""
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("[") and line.endswith("]"):
            section = line
        elif "=" in line and not line.startswith(("#", ";")):
            key, _, value = line.partition("=")
            if section == "[Service]":
                values.setdefault(key.strip(), []).append(value.strip())
            elif section == "[Unit]" and key.strip() == "Wants":
                waits += [w[len("sys-subsystem-net-devices-"):-len(".device")] for w in value.split()
                          if w.startswith("sys-subsystem-net-devices-") and w.endswith(".device")]

    def last(key, default=""):
        return values.get(key, [default])[-1].lower()

    def words(key):
        return [w.lstrip("-+") for v in values.get(key, []) for w in v.split()]

    truthy = ("yes", "true", "1", "on")
    home = last("ProtectHome")
    private = TMP_PLACES if last("PrivateTmp") in truthy else ()
    writable = None
    if last("ProtectSystem") == "strict":
        writable = (*[f"/var/lib/{d}" for d in words("StateDirectory")],
                    *[f"/var/log/{d}" for d in words("LogsDirectory")],
                    *[f"/var/cache/{d}" for d in words("CacheDirectory")],
                    *[f"/run/{d}" for d in words("RuntimeDirectory")],
                    *words("ReadWritePaths"), *private, "/dev", "/proc", "/sys")
    return Sandbox(hidden=HOME_PLACES if home in (*truthy, "tmpfs") else (), private=private,
                   read_only_home=home == "read-only", writable=writable, can_devices=tuple(waits))


# where systemd looks for a system unit's drop-ins, highest priority first (systemd.unit(5):
# /etc over /run over /usr/local/lib over /usr/lib; a name in a higher one hides the same name below)
DROPIN_ROOTS = (Path("/etc/systemd/system"), Path("/run/systemd/system"),
                Path("/usr/local/lib/systemd/system"), Path("/usr/lib/systemd/system"))


def dropin_dirs(unit_name: str) -> list[str]:
    """The drop-in folder names that apply to `unit_name`, as systemd (>= 246) reads them: the
    unit type's ("service.d"), each dash prefix's ("tracenet-.service.d"), the unit's own."""
    stem, dot, kind = unit_name.rpartition(".")
    parts = stem.split("-")
    prefixes = ["-".join(parts[:i]) + "-" for i in range(1, len(parts))]
    return [f"{kind}.d", *[f"{p}.{kind}.d" for p in prefixes], f"{unit_name}.d"]


def dropins(unit_name: str, roots=DROPIN_ROOTS) -> list[Path]:
    """The drop-in files systemd merges after the unit, in the order it applies them: every
    *.conf of every drop-in folder under every root, one per file name (the highest-priority
    root's), sorted by file name."""
    chosen: dict[str, Path] = {}
    for root in roots:
        for folder in dropin_dirs(unit_name):
            for conf in sorted((Path(root) / folder).glob("*.conf")):
                chosen.setdefault(conf.name, conf)
    return [chosen[name] for name in sorted(chosen)]


def read_unit(unit: Path, roots, text: str | None = None) -> Sandbox:
    """The sandbox of `unit` (or of `text`, a unit of that name about to be installed) with the
    drop-ins found under `roots`."""
    texts = [] if text is None else [text]
    for part in [*([unit] if text is None else []), *dropins(unit.name, roots)]:
        try:
            texts.append(part.read_text(errors="replace"))
        except OSError:   # unreadable, a dangling link: the warnings are advice, not a check
            continue
    return read_sandbox("\n".join(texts))


def unit_sandbox(installed: Path = INSTALLED_UNIT, roots=None) -> tuple[Path | None, Sandbox]:
    """The installed unit's sandbox (with its drop-ins: `systemctl edit`, packages, /run) where
    there is one, else the source tree's (with the drop-ins already installed, which will apply
    to it); (None, an empty Sandbox) where neither is here (a wheel without systemd/).  `roots`:
    the drop-in roots (default: the installed unit's folder, then systemd's others)."""
    if roots is None:
        roots = (installed.parent, *[r for r in DROPIN_ROOTS if r != installed.parent])
    for unit in (installed, SOURCE_UNIT):
        if unit.is_file():
            return unit, read_unit(unit, roots)
    return None, Sandbox()


def unreachable(reads: dict, writes: dict, sb: Sandbox) -> list[str]:
    """One line per path the service could not read (`reads`: name -> path) or keep what it
    writes (`writes`); empty and relative paths are skipped."""
    out = []
    for paths, writing in ((reads, False), (writes, True)):
        for name, path in paths.items():
            if path and path.startswith("/") and (why := _why_unreachable(path, sb, writing)):
                out.append(f"{name} {path}: {why}")
    return out


def _why_unreachable(path: str, sb: Sandbox, writing: bool) -> str:
    if top := under(path, sb.hidden):
        return f"hidden from the service (ProtectHome= covers {top})"
    if top := under(path, sb.private):
        return (f"written to the service's private {top}, gone when it stops (PrivateTmp=yes)" if writing
                else f"the service has its own empty {top} (PrivateTmp=yes)")
    if not writing:
        return ""
    if sb.read_only_home and under(path, HOME_PLACES):
        return "read-only to the service (ProtectHome=read-only)"
    if sb.writable is not None and not under(path, sb.writable):
        places = ", ".join(p for p in sb.writable if p.startswith("/var/") and p not in sb.private)
        return f"read-only to the service (ProtectSystem=strict; it may write {places})"
    return ""
