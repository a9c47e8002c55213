"""The WebXR page's vendored JavaScript: pinned tarballs, integrity, safe extraction, the
cache, serving, and the errors when offline. A local HTTP server stands in for the registry."""

from __future__ import annotations

import base64
import hashlib
import http.server
import io
import tarfile
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from astro_teleop.services.tracker_gateway.sources.base import TrackerSourceError
from astro_teleop.services.tracker_gateway.sources.webxr import WebXRConfig, WebXRSource
from astro_teleop.services.tracker_gateway.webxr_vendor import (
    PACKAGES,
    STAMP,
    VendorError,
    VendorPackage,
    check_integrity,
    ensure_vendor,
    is_cached,
    main,
    served_path,
)


def tarball(files: dict[str, bytes], links: dict[str, str] | None = None) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
        for name, target in (links or {}).items():
            info = tarfile.TarInfo(name)
            info.type = tarfile.SYMTYPE
            info.linkname = target
            tar.addfile(info)
    return buf.getvalue()


def sri(data: bytes) -> str:
    return "sha512-" + base64.b64encode(hashlib.sha512(data).digest()).decode()


FILES = {
    "package/build/lib.module.js": b"export const x = 1;\n",
    "package/build/lib.cjs": b"module.exports = 1;\n",
    "package/build/sub/deep.js": b"nope",
    "package/LICENSE": b"MIT\n",
    "package/../escape.js": b"evil",
    "other/root.js": b"evil",
}
DATA = tarball(FILES, links={"package/build/link.js": "/etc/passwd"})
PKG = VendorPackage(
    npm_name="@scope/lib",
    version="1.2.3",
    integrity=sri(DATA),
    files=("build/*.js", "LICENSE"),
    url_name="lib",
)


@pytest.fixture
def registry() -> Iterator[tuple[str, dict[str, bytes]]]:
    """A registry serving ``tarballs`` (path -> bytes) on loopback."""
    tarballs: dict[str, bytes] = {}

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            body = tarballs.get(self.path)
            self.send_response(200 if body is not None else 404)
            self.end_headers()
            self.wfile.write(body or b"")

        def log_message(self, *args: object) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", tarballs
    finally:
        server.shutdown()
        server.server_close()


def test_the_registry_url_of_a_scoped_package() -> None:
    assert PKG.tarball_url("https://r.example/") == "https://r.example/@scope/lib/-/lib-1.2.3.tgz"
    three = next(p for p in PACKAGES if p.npm_name == "three")
    assert three.tarball_url().endswith("/three/-/three-0.187.0.tgz")


def test_integrity_is_checked_before_anything_is_extracted() -> None:
    check_integrity(DATA, PKG.integrity, "lib")
    with pytest.raises(VendorError, match="integrity mismatch"):
        check_integrity(DATA + b"x", PKG.integrity, "lib")
    with pytest.raises(VendorError, match="unsupported"):
        check_integrity(DATA, "md5-abc", "lib")


def test_fetch_verify_extract_only_the_listed_files(
    registry: tuple[str, dict[str, bytes]], tmp_path: Path
) -> None:
    url, tarballs = registry
    tarballs["/@scope/lib/-/lib-1.2.3.tgz"] = DATA
    folder = ensure_vendor(tmp_path, registry=url, packages=(PKG,))
    root = folder / PKG.folder
    kept = sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())
    assert kept == [STAMP, "LICENSE", "build/lib.module.js"], kept  # no cjs, no deep, no link
    assert not (tmp_path / "escape.js").exists() and not (tmp_path.parent / "escape.js").exists()
    assert is_cached(PKG, tmp_path)
    # Cached: no download the second time (the registry has forgotten it).
    tarballs.clear()
    assert ensure_vendor(tmp_path, registry=url, packages=(PKG,)) == tmp_path


def test_a_tampered_tarball_is_refused_and_leaves_nothing(
    registry: tuple[str, dict[str, bytes]], tmp_path: Path
) -> None:
    url, tarballs = registry
    tarballs["/@scope/lib/-/lib-1.2.3.tgz"] = tarball({**FILES, "package/LICENSE": b"changed"})
    with pytest.raises(VendorError, match="integrity mismatch"):
        ensure_vendor(tmp_path, registry=url, packages=(PKG,))
    assert not (tmp_path / PKG.folder).exists()
    assert not is_cached(PKG, tmp_path)


def test_offline_and_not_cached_says_how_to_fetch(tmp_path: Path) -> None:
    with pytest.raises(VendorError, match="astro-teleop webxr-assets") as err:
        ensure_vendor(tmp_path, registry="http://127.0.0.1:9", packages=(PKG,), timeout_s=2.0)
    assert "cannot download" in str(err.value)
    with pytest.raises(VendorError, match="not in"):
        ensure_vendor(tmp_path, fetch_missing=False, packages=(PKG,))
    # The WebXR source fails at start with that reason (fetch_vendor = false: no download).
    src = WebXRSource(
        WebXRConfig(host="127.0.0.1", port=0, vendor_dir=tmp_path, fetch_vendor=False)
    )
    with pytest.raises(TrackerSourceError, match="webxr-assets"):
        src.open()
    assert main(["--dir", str(tmp_path), "--check", "--quiet"]) == 1


def test_a_half_extracted_folder_is_not_used(tmp_path: Path) -> None:
    folder = tmp_path / PKG.folder
    (folder / "build").mkdir(parents=True)
    (folder / "build" / "lib.module.js").write_text("partial")
    assert not is_cached(PKG, tmp_path)  # no stamp
    (folder / STAMP).write_text("sha512-other\n")
    assert not is_cached(PKG, tmp_path)  # another version's stamp


def test_the_pinned_packages_are_cached_and_served_by_path(tmp_path: Path) -> None:
    """The real pins (fetched by ``./teleop``, or here once): every file the page imports."""
    folder = ensure_vendor()
    for pkg in PACKAGES:
        assert is_cached(pkg, folder), pkg
    assert served_path(folder, "three/build/three.module.js") is not None
    assert served_path(folder, "three/build/three.core.js") is not None  # module imports it
    assert served_path(folder, "msgpack/dist.esm/index.mjs") is not None
    assert served_path(folder, "msgpack/dist.esm/utils/utf8.mjs") is not None
    for bad in ("three/.integrity", "three/../msgpack-3.1.3/LICENSE", "three/", "x/y.js", ""):
        assert served_path(folder, bad) is None, bad
    index = (Path(__file__).parents[1] / "services/tracker_gateway/webxr/index.html").read_text()
    for spec in ("/vendor/three/build/three.module.js", "/vendor/msgpack/dist.esm/index.mjs"):
        assert spec in index
