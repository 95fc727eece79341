"""tracenet install-service: lay out the runtime on a robot (or into a staging root for an image).

Files, each under --root (default /):
  PREFIX/venv/                         a virtual environment with the robot part (no torch), or a
                                       link to an existing one (--venv PATH)
  CONFIG_DIR/runtime.toml              the documented default configuration (kept if present);
                                       with --model, its path and SHA-256 pin
  /var/lib/tracenet/model.onnx         --model, copied
  /etc/systemd/system/tracenet-runtime.service
  /etc/systemd/network/80-can0.network (and 80-vcan0.netdev/.network with --vcan)
  /usr/lib/sysusers.d/tracenet.conf    the dedicated user, in the video group
It runs nothing as root; it prints the systemctl steps to finish.
"""
HELP = "install the runtime daemon as a systemd service (venv, config, units)"


def _model_path() -> str:
    """Where --model installs the file: the daemon's default [model] path."""
    from runtime.config import ModelConfig

    return ModelConfig.path


def _kept_model_path(config_path) -> str:
    """The [model] path a kept runtime.toml loads, as the daemon reads it (relative paths
    resolved, the default where the line is left out); a config the daemon would refuse is
    refused here too, naming the key."""
    from runtime.config import load_config

    return str(load_config(config_path).model.path)


def add_arguments(p):
    p.add_argument("--root", default="/", help="install into this root folder (staging/tests; default /)")
    p.add_argument("--prefix", default="/opt/tracenet", help="where the venv lives on the robot (default %(default)s)")
    p.add_argument("--config-dir", default="/etc/tracenet", help="configuration folder (default %(default)s)")
    p.add_argument("--venv", default=None, metavar="PATH",
                   help="link this existing virtual environment instead of creating one with pip")
    p.add_argument("--model", default=None, help="copy this ONNX model in and pin its SHA-256 in the config")
    p.add_argument("--vcan", action="store_true", help="also install the vcan0 netdev (bench machines)")
    p.add_argument("--can-interface", default="can0", metavar="NAME",
                   help="the CAN interface the daemon uses (default %(default)s): the unit waits for this "
                        "device and networkd brings it up (80-NAME.network); the [can] channel must name it too")
    p.add_argument("--force", action="store_true",
                   help="overwrite an existing runtime.toml, and unit or network files edited since the last "
                        "install (those kept beside as NAME.tracenet-old)")


def hidden_python(venv, unit_text: str | None = None, roots=None) -> str:
    """Where the service could not reach the venv's interpreter (the unit's ProtectHome= and
    PrivateTmp=, read from `unit_text`, the unit this installs (default: the source tree's), with
    the drop-ins already under `roots` (default: systemd's folders), which will apply to it): the
    path under /home, /root, /run/user, /tmp or /var/tmp of the venv itself or of its base Python
    (pyvenv.cfg `home`), or "" when neither is."""
    from pathlib import Path

    from tracenet.service_sandbox import DROPIN_ROOTS, SOURCE_UNIT, read_unit, under

    sb = read_unit(SOURCE_UNIT, DROPIN_ROOTS if roots is None else roots, unit_text)

    venv = Path(venv).resolve()
    places = [str(venv)]
    cfg = venv / "pyvenv.cfg"
    if cfg.is_file():
        for line in cfg.read_text(errors="replace").splitlines():
            key, _, value = line.partition("=")
            if key.strip() == "home" and value.strip():
                places.append(str(Path(value.strip()).resolve()))
    for place in places:
        if under(place, (*sb.hidden, *sb.private)):
            return place
    return ""


def _read_manifest(path) -> dict:
    """{robot path: sha256} of what the last install wrote; {} before the first (or an install
    older than the manifest)."""
    import json

    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return {str(k): str(v) for k, v in data.items()} if isinstance(data, dict) else {}


def _stage(root, path):
    from pathlib import Path

    return Path(root) / str(path).lstrip("/")


def run(args) -> int:
    import os

    # the service user must read what root installs: sudo keeps the caller's umask, and a
    # hardened 027 / 077 made /etc/tracenet, the venv and the model unreadable to it
    old = os.umask(0o022)
    try:
        return _install(args)
    finally:
        os.umask(old)


def _install(args) -> int:
    import hashlib
    import json
    import os
    import re
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    from runtime.drivelog import atomic_write_text

    repo = Path(__file__).resolve().parents[2]
    units = repo / "systemd"
    if not (units / "tracenet-runtime.service").is_file():
        raise OSError(f"{units}: the systemd/ folder of the source tree is missing")
    for opt in ("prefix", "config_dir"):
        if not str(getattr(args, opt)).startswith("/"):
            raise ValueError(f"--{opt.replace('_', '-')} must be an absolute path on the robot")
    if not re.fullmatch(r"[A-Za-z0-9_.-]{1,15}", args.can_interface) or args.can_interface in (".", ".."):
        # a Linux interface name: at most 15 bytes (IFNAMSIZ - 1), no '/' or whitespace
        raise ValueError(f"--can-interface '{args.can_interface}': not a network interface name (1-15 of A-Z a-z 0-9 _ . -)")
    root, prefix, confdir = Path(args.root), args.prefix.rstrip("/"), args.config_dir.rstrip("/")
    written, kept_edits = [], []
    # what the last install wrote, by path and sha256: a file that differs from it was edited on
    # the robot, and is kept (the new one beside it), as dpkg keeps an edited conffile
    manifest_path = _stage(root, f"{prefix}/install-manifest.json")
    manifest = _read_manifest(manifest_path)

    had_manifest = bool(manifest)
    old_conffiles = {p for p in manifest if p.startswith("/etc/systemd/")}

    def put(path, text, mode=0o644, conffile=False):
        dest = _stage(root, path)
        new_sha = hashlib.sha256(text.encode()).hexdigest()
        old_conffiles.discard(path)
        if conffile and dest.is_file():
            old = dest.read_text(errors="replace")
            old_sha = hashlib.sha256(old.encode()).hexdigest()
            # edited since we wrote it, or (with a manifest) a file we never wrote: an admin's own
            edited = old_sha != new_sha and (old_sha != manifest[path] if path in manifest else had_manifest)
            if edited and not args.force:
                atomic_write_text(dest.with_name(dest.name + ".tracenet-new"), text)
                kept_edits.append(dest)   # the manifest keeps the last version this installer wrote
                return
            if old_sha != new_sha and (edited or path not in manifest):
                # replaced under --force, or from an install older than the manifest: kept aside
                atomic_write_text(dest.with_name(dest.name + ".tracenet-old"), old)
        atomic_write_text(dest, text)
        os.chmod(dest, mode)
        written.append(dest)
        manifest[path] = new_sha

    if args.model:  # refuse a model the daemon would refuse, before a venv is made or linked
        from runtime.inference import ModelSession

        ModelSession(args.model, warmup_runs=1)

    # 1. the virtual environment
    venv = _stage(root, f"{prefix}/venv")
    if args.venv:
        src = Path(args.venv).resolve()
        if not (src / "bin" / "python").exists():
            raise OSError(f"{src}: not a virtual environment (no bin/python)")
        venv.parent.mkdir(parents=True, exist_ok=True)
        if venv.is_symlink() or venv.exists():
            if not venv.is_symlink():
                raise OSError(f"{venv}: exists and is not a link; remove it or leave out --venv")
            venv.unlink()
        venv.symlink_to(src)
        print(f"venv: {venv} -> {src}")
    elif not (venv / "bin" / "tracenet").exists():
        print(f"venv: creating {venv} and installing {repo} (robot part, no torch) ...", flush=True)
        for cmd in ([sys.executable, "-m", "venv", str(venv)], [str(venv / "bin" / "pip"), "install", "-q", str(repo)]):
            if subprocess.run(cmd).returncode != 0:
                raise OSError(f"{venv}: '{' '.join(cmd)}' failed (its output is above); pip needs a package "
                              "index or a wheel mirror. Remove the half-made venv before trying again")
    else:
        print(f"venv: {venv} already there")

    # 2. the model and the configuration
    config_path = _stage(root, f"{confdir}/runtime.toml")
    text = (units / "runtime.toml").read_text()
    # a kept config is read before the model is replaced: one that does not load must leave
    # the old model and its pin in place, not a new model the old pin refuses
    keep = config_path.exists() and not args.force
    loads = _kept_model_path(config_path) if keep and args.model else None
    if args.model:
        from runtime.inference import sha256_file

        dest = _stage(root, _model_path())
        dest.parent.mkdir(parents=True, exist_ok=True)
        from runtime.files import atomic_path

        with atomic_path(dest, suffix=".onnx") as tmp:  # a running daemon never sees half a model
            shutil.copyfile(args.model, tmp)
        written.append(dest)
        pin = f'sha256 = "{sha256_file(dest)}"'
        text = re.sub(r'(?m)^sha256 = ""', pin, text, count=1)
    if keep:
        if not args.model:
            print(f"config: {config_path} kept (--force overwrites it)")
        elif loads != _model_path():
            # a pin of the new model on the file it does load would stop the daemon
            print(f"config: {config_path} kept; its [model] path is {loads}, not the model just installed "
                  f"at {_model_path()}, so its pin was left as it is (set path = \"{_model_path()}\" to run "
                  "the new model)")
        else:  # the kept config must pin the model just installed, or the daemon refuses it
            # any TOML spelling of the key (sha256="..", '..', indented, spaces around '=')
            any_pin = r'''(?m)^[ \t]*sha256[ \t]*=[ \t]*("[^"\n]*"|'[^'\n]*')'''
            kept, n = re.subn(any_pin, pin, config_path.read_text(), count=1)
            if n:
                atomic_write_text(config_path, kept)
                print(f"config: {config_path} kept, its [model] sha256 pin updated to the new model")
            else:
                print(f"config: {config_path} kept; it has no [model] sha256 pin, so none was set "
                      f"(add {pin} under [model] to pin the new model)")
    else:
        put(f"{confdir}/runtime.toml", text)

    # 3. the units, with the paths of this install
    unit_path = "/etc/systemd/system/tracenet-runtime.service"
    update = _stage(root, unit_path).exists()   # a running service must be restarted to see it
    service = (units / "tracenet-runtime.service").read_text()
    service = service.replace("/opt/tracenet", prefix).replace("/etc/tracenet", confdir)
    # the unit waits for the interface's device: one that never appears holds each start for the
    # device timeout (90 s) before it goes on without it
    can = args.can_interface
    service = service.replace("sys-subsystem-net-devices-can0.device", f"sys-subsystem-net-devices-{can}.device")
    put(unit_path, service, conffile=True)
    network = (units / "80-can0.network").read_text().replace("\nName=can0\n", f"\nName={can}\n")
    put(f"/etc/systemd/network/80-{can}.network", network, conffile=True)
    if args.vcan:
        put("/etc/systemd/network/80-vcan0.netdev", (units / "80-vcan0.netdev").read_text(), conffile=True)
        put("/etc/systemd/network/80-vcan0.network", (units / "80-vcan0.network").read_text(), conffile=True)
    put("/usr/lib/sysusers.d/tracenet.conf", (units / "tracenet.sysusers").read_text())
    docs = repo / "docs" / "runtime.md"
    if docs.is_file():
        put(f"{prefix}/docs/runtime.md", docs.read_text())

    for path in sorted(old_conffiles):   # written by the last install, not by this one (--can-interface changed)
        dest = _stage(root, path)
        if dest.is_file() and hashlib.sha256(dest.read_bytes()).hexdigest() == manifest[path]:
            dest.unlink()
            print(f"removed {dest} (the last install's, not this one's)")
        elif dest.is_file():
            print(f"warning: {dest} is the last install's, edited since, and no longer written; left in place",
                  file=sys.stderr)
        manifest.pop(path)
    atomic_write_text(manifest_path, json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    for w in written:
        print(f"wrote {w}")
    for k in kept_edits:
        print(f"warning: {k} was edited since the last install and is kept; the new version is "
              f"{k.name}.tracenet-new beside it (merge it, or --force to replace; a drop-in survives "
              "updates)", file=sys.stderr)
    from tracenet.service_sandbox import DROPIN_ROOTS

    hidden = hidden_python(venv, service, [_stage(root, str(r)) for r in DROPIN_ROOTS])
    if hidden:  # said last, where it is read, and after any error that stops the install
        print(f"warning: the venv's Python lies under {hidden}, which the unit's ProtectHome= / PrivateTmp= hide "
              "from the service: it will not start. Make the venv from a system Python (e.g. /usr/bin/python3 -m "
              "tracenet.cli install-service), or add a drop-in with ProtectHome=read-only", file=sys.stderr)
    print("to finish (as root): systemd-sysusers && systemctl daemon-reload && systemctl restart systemd-networkd"
          " && systemctl enable --now tracenet-runtime.service"
          + (" && systemctl restart tracenet-runtime.service   (already installed: enable --now does not restart "
             "a running service, which would keep the old model)" if update else ""))
    return 0
