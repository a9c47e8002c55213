"""The WebXR page's third-party JavaScript: pinned npm tarballs, verified, cached, served locally.

The operator page draws the robot with three.js and decodes the gateway's binary frames with
``@msgpack/msgpack``. Neither is committed to this repository nor loaded from a CDN at run
time: :func:`ensure_vendor` downloads each package's tarball once from the npm registry,
checks it against the ``integrity`` (Subresource-Integrity sha512, as in ``package-lock.json``)
pinned in :data:`PACKAGES`, and extracts only the files the page imports into a cache folder.
The gateway serves that folder under ``/vendor/<name>/`` and ``index.html`` maps the bare
module names to it with an import map (native ES modules: no bundler, no build step).

Where: ``$ASTRO_TELEOP_WEBXR_VENDOR`` if set, else ``$XDG_CACHE_HOME/astro-teleop/webxr-vendor``
(``~/.cache/...``), one sub-folder per ``<name>-<version>`` with a ``.integrity`` stamp written
last, so a half-extracted folder is never used. ``./teleop up`` / ``./teleop test`` and the
Dockerfile fetch them (``astro-teleop webxr-assets``); the WebXR source fetches them lazily at
start if they are still missing, and fails with a clear error when offline.
"""

from __future__ import annotations

import argparse
import base64
import fnmatch
import hashlib
import io
import logging
import os
import shutil
import sys
import tarfile
import tempfile
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("astro_teleop.tracker_gateway.webxr")

DEFAULT_REGISTRY = "https://registry.npmjs.org"
ENV_DIR = "ASTRO_TELEOP_WEBXR_VENDOR"
ENV_REGISTRY = "ASTRO_TELEOP_NPM_REGISTRY"
STAMP = ".integrity"
MAX_TARBALL_BYTES = 64 << 20
"""A tarball larger than this is refused before it is hashed [bytes]."""


class VendorError(RuntimeError):
    """A vendored package is missing and cannot be fetched, or fails its integrity check."""


@dataclass(frozen=True)
class VendorPackage:
    """One pinned npm package the page imports.

    Attributes:
        npm_name: the package's name on the registry (``three``, ``@msgpack/msgpack``).
        version: exact version.
        integrity: the tarball's ``dist.integrity`` (``sha512-<base64>``), as the registry and
            ``package-lock.json`` give it; a tarball with another digest is refused.
        files: glob patterns (relative to the tarball's ``package/``) of the files kept.
        url_name: served at ``/vendor/<url_name>/`` (the import map's target).
    """

    npm_name: str
    version: str
    integrity: str
    files: tuple[str, ...]
    url_name: str

    @property
    def folder(self) -> str:
        """Cache sub-folder: ``<url_name>-<version>``."""
        return f"{self.url_name}-{self.version}"

    def tarball_url(self, registry: str = DEFAULT_REGISTRY) -> str:
        """The registry's tarball address (``<registry>/<name>/-/<basename>-<version>.tgz``)."""
        base = self.npm_name.rsplit("/", 1)[-1]
        return f"{registry.rstrip('/')}/{self.npm_name}/-/{base}-{self.version}.tgz"


PACKAGES: tuple[VendorPackage, ...] = (
    VendorPackage(
        npm_name="three",
        version="0.187.0",
        integrity="sha512-Qiu7R+Cmh8CstZsY1uJOSWnVlfo7ZtNLV7mF8Jltk3LB3AtDu9cRZlcnRKkAk8Y4z6KKw35z7Y7Urd7jWY8etA==",
        files=("build/three.module.js", "build/three.core.js", "LICENSE", "package.json"),
        url_name="three",
    ),
    VendorPackage(
        npm_name="@msgpack/msgpack",
        version="3.1.3",
        integrity="sha512-47XIizs9XZXvuJgoaJUIE2lFoID8ugvc0jzSHP+Ptfk8nTbnR8g788wv48N03Kx0UkAv559HWRQ3yzOgzlRNUA==",
        files=("dist.esm/*.mjs", "dist.esm/utils/*.mjs", "LICENSE", "package.json"),
        url_name="msgpack",
    ),
)
"""What the page imports (``index.html``'s import map names these paths)."""


def default_vendor_dir() -> Path:
    """``$ASTRO_TELEOP_WEBXR_VENDOR``, else ``$XDG_CACHE_HOME`` (``~/.cache``)
    ``/astro-teleop/webxr-vendor``."""
    env = os.environ.get(ENV_DIR)
    if env:
        return Path(env).expanduser()
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache) / "astro-teleop" / "webxr-vendor"


def check_integrity(data: bytes, integrity: str, what: str) -> None:
    """Raise :class:`VendorError` unless ``data``'s digest is the SRI string ``integrity``."""
    algo, _, expected = integrity.partition("-")
    if algo not in ("sha512", "sha384", "sha256") or not expected:
        raise VendorError(f"{what}: unsupported integrity string {integrity!r}")
    got = base64.b64encode(hashlib.new(algo, data).digest()).decode()
    if got != expected:
        raise VendorError(
            f"{what}: integrity mismatch: expected {algo}-{expected}, got {algo}-{got} "
            "(a changed or corrupted tarball; nothing was extracted)"
        )


def is_cached(pkg: VendorPackage, vendor_dir: Path) -> bool:
    """Whether ``pkg`` is fully extracted in ``vendor_dir`` (its stamp names its integrity)."""
    stamp = vendor_dir / pkg.folder / STAMP
    try:
        return stamp.read_text().strip() == pkg.integrity
    except OSError:
        return False


def extract(data: bytes, pkg: VendorPackage, vendor_dir: Path) -> Path:
    """Extract ``pkg``'s :attr:`~VendorPackage.files` from its verified tarball ``data``.

    Only regular files under ``package/`` that match a pattern are written (no links, no path
    outside the folder); the folder is built beside the target and renamed into place, then
    stamped. Returns the package's folder.
    """
    vendor_dir.mkdir(parents=True, exist_ok=True)
    target = vendor_dir / pkg.folder
    tmp = Path(tempfile.mkdtemp(prefix=f".{pkg.folder}-", dir=vendor_dir))
    try:
        kept = 0
        with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
            for member in tar.getmembers():
                if not member.isfile() or not member.name.startswith("package/"):
                    continue
                rel = member.name.removeprefix("package/")
                parts = Path(rel).parts
                if ".." in parts or Path(rel).is_absolute():
                    continue
                if not any(
                    fnmatch.fnmatchcase(rel, p) and rel.count("/") == p.count("/")
                    for p in pkg.files
                ):
                    continue
                src = tar.extractfile(member)
                if src is None:
                    continue
                out = tmp / rel
                out.parent.mkdir(parents=True, exist_ok=True)
                out.write_bytes(src.read())
                kept += 1
        missing = [p for p in pkg.files if not any(tmp.glob(p))]
        if missing:
            raise VendorError(f"{pkg.npm_name}@{pkg.version}: the tarball has no {missing}")
        tmp.chmod(0o755)  # mkdtemp makes it 0700; the files are for any user of the machine
        if target.exists():
            shutil.rmtree(target, ignore_errors=True)
        try:
            tmp.rename(target)
        except OSError:
            if is_cached(pkg, vendor_dir):  # another process extracted it meanwhile
                return target
            raise
        (target / STAMP).write_text(pkg.integrity + "\n")
        log.info("vendored %s@%s (%d files) in %s", pkg.npm_name, pkg.version, kept, target)
        return target
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def fetch(pkg: VendorPackage, registry: str, timeout_s: float) -> bytes:
    """Download ``pkg``'s tarball and check its integrity."""
    url = pkg.tarball_url(registry)
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as resp:
            data = resp.read(MAX_TARBALL_BYTES + 1)
    except (urllib.error.URLError, OSError) as exc:
        raise VendorError(f"cannot download {url}: {exc}") from exc
    if len(data) > MAX_TARBALL_BYTES:
        raise VendorError(f"{url}: larger than {MAX_TARBALL_BYTES} bytes; refused")
    check_integrity(data, pkg.integrity, f"{pkg.npm_name}@{pkg.version} ({url})")
    return data


def ensure_vendor(
    vendor_dir: Path | None = None,
    registry: str | None = None,
    fetch_missing: bool = True,
    timeout_s: float = 60.0,
    packages: tuple[VendorPackage, ...] = PACKAGES,
) -> Path:
    """Make sure every package is in ``vendor_dir`` (default :func:`default_vendor_dir`),
    downloading and verifying the missing ones; returns the folder.

    Raises:
        VendorError: a package is missing and ``fetch_missing`` is false or the download
            fails (offline), naming the command that fetches them; or a tarball fails its
            integrity check.
    """
    vendor_dir = (vendor_dir or default_vendor_dir()).expanduser()
    registry = registry or os.environ.get(ENV_REGISTRY) or DEFAULT_REGISTRY
    for pkg in packages:
        if is_cached(pkg, vendor_dir):
            continue
        if not fetch_missing:
            raise VendorError(
                f"{pkg.npm_name}@{pkg.version} is not in {vendor_dir}; fetch it once with "
                "`astro-teleop webxr-assets` (needs the npm registry)"
            )
        try:
            data = fetch(pkg, registry, timeout_s)
        except VendorError as exc:
            raise VendorError(
                f"the WebXR page needs {pkg.npm_name}@{pkg.version} and it is not cached in "
                f"{vendor_dir}: {exc}. Fetch it where the registry is reachable with "
                f"`astro-teleop webxr-assets --dir {vendor_dir}` (or set {ENV_DIR} to a "
                "folder that has it)"
            ) from exc
        extract(data, pkg, vendor_dir)
    return vendor_dir


def served_path(vendor_dir: Path, url_path: str) -> Path | None:
    """The cached file for ``/vendor/<url_name>/<file>`` (``url_path`` without the
    ``/vendor/`` prefix), or None if it is not one of the vendored files."""
    name, _, rel = url_path.partition("/")
    for pkg in PACKAGES:
        if pkg.url_name != name or not rel:
            continue
        root = (vendor_dir / pkg.folder).resolve()
        target = (root / rel).resolve()
        if target.is_relative_to(root) and target.is_file() and target.name != STAMP:
            return target
    return None


# --------------------------------------------------------------------------- command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--dir",
        type=Path,
        default=None,
        help=f"cache folder (default: ${ENV_DIR} or ~/.cache/astro-teleop/webxr-vendor)",
    )
    parser.add_argument(
        "--registry", default=None, help=f"npm registry (default: ${ENV_REGISTRY} or npmjs.org)"
    )
    parser.add_argument(
        "--check", action="store_true", help="only check that they are cached (exit 1 if not)"
    )
    parser.add_argument("--quiet", action="store_true", help="print nothing on success")


def run(args: argparse.Namespace) -> int:
    try:
        folder = ensure_vendor(args.dir, args.registry, fetch_missing=not args.check)
    except VendorError as exc:
        print(f"astro-teleop webxr-assets: {exc}", file=sys.stderr)
        return 1
    if not args.quiet:
        names = ", ".join(f"{p.npm_name}@{p.version}" for p in PACKAGES)
        print(f"WebXR page assets ({names}) verified in {folder}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m astro_teleop.services.tracker_gateway.webxr_vendor`` (what ``./teleop``
    runs: no other module is imported)."""
    parser = argparse.ArgumentParser(prog="astro-teleop webxr-assets", description=__doc__)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
