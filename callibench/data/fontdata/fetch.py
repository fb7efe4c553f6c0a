"""Fetch, verify, extract and cache the pinned npm packages that hold the character data.

Every package is fetched by name and pinned version with the ordinary client
(``npm pack NAME@VERSION``), or taken from a folder of tarballs a user supplies by
hand (``--from DIR``). Its tarball is checked against the sha512 integrity that the
npm registry publishes for that version, extracted member by member (no member may
leave the cache, no links or special files), and cached as::

    <data>/tarballs/<npm-pack file name>.tgz
    <data>/packages/<name>@<version>/...        the package's files, "package/" stripped
    <data>/packages/<name>@<version>/.callibench-manifest.json

The manifest records the tarball integrity and each extracted file's size and
sha256, so a damaged cache entry is found by checksum and rebuilt. Every write goes
to a temporary path in the same folder and is renamed into place, so an interrupted
run never leaves a half-written entry behind.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import shutil
import subprocess
import tarfile
import tempfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Iterable

from ...hashing import file_sha256
from ...config import data_dir  # re-exported: the data directory is defined in callibench.config

__all__ = [
    "PackagePin",
    "PINS",
    "HANZI_WRITER_DATA",
    "FetchError",
    "UnsafeArchiveError",
    "data_dir",
    "package_dir",
    "ensure_package",
    "prepare_packages",
    "safe_extract",
    "sha512_integrity",
]

MANIFEST = ".callibench-manifest.json"


class FetchError(RuntimeError):
    """A package could not be fetched or verified; the message names the package and the fix."""


class UnsafeArchiveError(FetchError):
    """A tarball member would escape the cache, is a link or special file, or repeats a path."""


class ArchiveError(FetchError):
    """A tarball is malformed (not gzip/tar, truncated, recursive headers) or exceeds a bound."""


# Bounds on one archive (docs/font-data.md): the pinned packages hold about 10,000 files and
# unpack to under 35 MB at a ratio under 3 (measured); a tarball beyond these is refused before it fills
# the disk. Raise them through safe_extract's arguments for a larger package.
ARCHIVE_MAX_MEMBERS = 20_000
ARCHIVE_MAX_BYTES = 1 << 30
ARCHIVE_MAX_RATIO = 100.0


@dataclass(frozen=True)
class PackagePin:
    """One npm package pinned to a version and the registry's sha512 integrity of its tarball.

    Attributes:
        name: npm package name, e.g. ``@fontsource/long-cang``.
        version: exact version.
        integrity: Subresource-Integrity string ``sha512-<base64>`` from ``npm view NAME@VERSION dist.integrity``.
        licence: SPDX id or licence name of the package's content.
    """

    name: str
    version: str
    integrity: str
    licence: str

    @property
    def spec(self) -> str:
        """``NAME@VERSION`` as given to ``npm pack``."""
        return f"{self.name}@{self.version}"

    @property
    def tarball_name(self) -> str:
        """The file name ``npm pack`` writes: scope '@a/b' becomes 'a-b'."""
        return f"{self.name.lstrip('@').replace('/', '-')}-{self.version}.tgz"

    @property
    def dir_name(self) -> str:
        """Folder name of the extracted package under ``<data>/packages``."""
        return f"{self.name.lstrip('@').replace('/', '-')}@{self.version}"


HANZI_WRITER_DATA = PackagePin(
    "hanzi-writer-data",
    "2.0.1",
    "sha512-nbQwM+MaryGoq7pBMIZLCd3lFq03nXuJuwku1+6UbjL58uU+9OULVcMkoNvNuJSoIV7f1bbPRfD4D/LQa5S7qg==",
    "Arphic Public License",
)
MA_SHAN_ZHENG = PackagePin(
    "@fontsource/ma-shan-zheng",
    "5.3.1",
    "sha512-cGGn7Yje2RSduXVxEk+rCfNZyD/T/7FMGj03LNPiK8TRL9Sing0tq1zJF3n+W29szPqgb2RNs5oIvmm+ikeI+Q==",
    "OFL-1.1",
)
LONG_CANG = PackagePin(
    "@fontsource/long-cang",
    "5.3.0",
    "sha512-lCcBJb+LWZpYCVtGvQRiZPy5/EaGPuYLycpJXUIOz28EYGGqhTVWBRqY6ucaW8l1F8gvfjutY1PoAPUrFiP0wg==",
    "OFL-1.1",
)
ZHI_MANG_XING = PackagePin(
    "@fontsource/zhi-mang-xing",
    "5.3.0",
    "sha512-V21yCCm5o2PHdXF2P9KKh7uiqL8QFFuII4DRQkpG24tfyDzJPchXKsxkcvKM43xEPvQKdbhHCBbXEFjcm/TUCQ==",
    "OFL-1.1",
)
LIU_JIAN_MAO_CAO = PackagePin(
    "@fontsource/liu-jian-mao-cao",
    "5.3.0",
    "sha512-OaFm4okm77XoGA9jp1J89tDjdWlzb68yJCUL7LV75QxUWF/qOBRVqmhP7XFFsgcn/PL+nc2dPvRGT/8yit5LZg==",
    "OFL-1.1",
)

# Every package `callibench data prepare` fetches, in order.
PINS: tuple[PackagePin, ...] = (HANZI_WRITER_DATA, MA_SHAN_ZHENG, LONG_CANG, ZHI_MANG_XING, LIU_JIAN_MAO_CAO)


def sha512_integrity(path: Path) -> str:
    """The Subresource-Integrity string ``sha512-<base64>`` of a file, as npm publishes it."""
    h = hashlib.sha512()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return "sha512-" + base64.b64encode(h.digest()).decode("ascii")


def _member_relpath(name: str) -> PurePosixPath | None:
    """The path a tar member lands at, "package/" stripped; None for the top folder itself.

    Raises UnsafeArchiveError for absolute paths, drive letters and '..' components: such a
    member could write outside the cache.
    """
    p = PurePosixPath(name.replace("\\", "/"))
    if p.is_absolute() or (p.parts and ":" in p.parts[0]) or ".." in p.parts:
        raise UnsafeArchiveError(f"tar member {name!r} would be written outside the cache; refusing the archive")
    parts = [q for q in p.parts if q not in ("", ".")]
    # npm tarballs put everything under one top folder ("package/" by convention).
    if parts and len(parts) >= 1:
        parts = parts[1:]
    return PurePosixPath(*parts) if parts else None


def safe_extract(
    tarball: Path,
    dest: Path,
    *,
    progress: bool = False,
    desc: str = "",
    max_members: int = ARCHIVE_MAX_MEMBERS,
    max_bytes: int = ARCHIVE_MAX_BYTES,
    max_ratio: float = ARCHIVE_MAX_RATIO,
) -> dict[str, list]:
    """Extract an npm tarball into the (new, empty) folder ``dest``, member by member.

    Only regular files and folders are accepted; symbolic links, hard links, devices and
    FIFOs, absolute paths, '..' components and two members landing on one path raise
    UnsafeArchiveError before anything is written, and every target path is checked to
    resolve inside ``dest``. More than ``max_members`` members, more than ``max_bytes`` in
    all, or more than ``max_ratio`` times the tarball's size, and a malformed archive (not
    gzip/tar, truncated, chained headers), raise ArchiveError, also before anything is written.
    The top folder of the archive ("package/") is stripped.

    Returns the manifest ``{relative path: [size bytes, sha256 hex]}`` of what was written.
    """
    import zlib

    from tqdm import tqdm

    dest = Path(dest)
    tarball = Path(tarball)
    packed = max(tarball.stat().st_size, 1)
    budget = min(max_bytes, int(max_ratio * packed))
    malformed = (tarfile.TarError, EOFError, OSError, zlib.error, RecursionError, ValueError, UnicodeError)
    try:
        tf = tarfile.open(tarball, "r:*")
    except malformed as e:
        raise ArchiveError(f"{tarball.name} is not a readable tar archive ({type(e).__name__}: {e}); delete it to fetch it again") from None
    files: dict[str, list] = {}
    with tf:
        members: list[tarfile.TarInfo] = []
        seen: dict[str, str] = {}
        total = 0
        root = dest.resolve() if dest.exists() else (dest.parent.resolve() / dest.name)
        try:
            for m in tf:  # validate everything before writing anything
                members.append(m)
                if len(members) > max_members:
                    raise ArchiveError(f"{tarball.name} has more than {max_members} members; refusing the archive")
                if not (m.isfile() or m.isdir()):
                    kind = "link" if (m.issym() or m.islnk()) else "special file"
                    raise UnsafeArchiveError(f"tar member {m.name!r} in {tarball.name} is a {kind}; refusing the archive")
                rel = _member_relpath(m.name)
                if rel is None:
                    continue
                # Lexical check only: '..' and absolute names are refused above and links are refused,
                # so nothing can lead outside ``dest`` (a resolve() per member made 20,000 members slow).
                if not (root / rel).is_relative_to(root):
                    raise UnsafeArchiveError(f"tar member {m.name!r} resolves outside the cache; refusing the archive")
                key = rel.as_posix()
                if key in seen and not (m.isdir() and seen[key] == "dir"):
                    raise UnsafeArchiveError(f"tar members {seen.get(key + '#name', key)!r} and {m.name!r} in {tarball.name} land on one path; refusing the archive")
                seen[key], seen[key + "#name"] = ("dir" if m.isdir() else "file"), m.name
                total += int(m.size) if m.isfile() else 0
                if total > budget:
                    raise ArchiveError(
                        f"{tarball.name} unpacks to more than {budget} bytes (bounds: {max_bytes} bytes, {max_ratio:g} x its "
                        f"{packed} bytes); refusing the archive"
                    )
        except malformed as e:
            raise ArchiveError(f"{tarball.name} is malformed ({type(e).__name__}: {e}); delete it to fetch it again") from None
        dest.mkdir(parents=True, exist_ok=True)
        root = dest.resolve()
        try:
            for m in tqdm(members, desc=desc or f"extract {tarball.name}", unit="file", disable=not progress, leave=False):
                rel = _member_relpath(m.name)
                if rel is None:
                    continue
                target = root / rel
                if m.isdir():
                    target.mkdir(parents=True, exist_ok=True)
                    continue
                target.parent.mkdir(parents=True, exist_ok=True)
                src = tf.extractfile(m)
                if src is None:  # pragma: no cover - isfile() members always have data
                    raise UnsafeArchiveError(f"tar member {m.name!r} has no data")
                h = hashlib.sha256()
                with src, open(target, "wb") as out:
                    for block in iter(lambda: src.read(1 << 20), b""):
                        h.update(block)
                        out.write(block)
                files[rel.as_posix()] = [int(m.size), h.hexdigest()]
        except (tarfile.TarError, EOFError, zlib.error) as e:
            raise ArchiveError(f"{tarball.name} is truncated or corrupt ({type(e).__name__}: {e}); delete it to fetch it again") from None
    return files


def package_dir(pin: PackagePin, data: str | os.PathLike[str] | None = None) -> Path:
    """Folder of the extracted package ``pin`` in the data directory (may not exist yet)."""
    return data_dir(data) / "packages" / pin.dir_name


def _manifest_ok(pkg: Path, pin: PackagePin, *, full: bool) -> bool:
    """True when ``pkg`` holds a complete extraction of ``pin``: manifest present with the pinned
    integrity and, with ``full``, every listed file present with its recorded size and sha256."""
    try:
        man = json.loads((pkg / MANIFEST).read_text("utf-8"))
    except (OSError, ValueError):
        return False
    if man.get("integrity") != pin.integrity or man.get("spec") != pin.spec:
        return False
    if not full:
        return True
    for rel, (size, digest) in man["files"].items():
        p = pkg / rel
        try:
            if p.stat().st_size != size:
                return False
        except OSError:
            return False
        if file_sha256(p) != digest:
            return False
    return True


def _npm_pack(pin: PackagePin, into: Path) -> Path:
    """Run ``npm pack NAME@VERSION`` with the tarball written into ``into``; returns its path."""
    hint = (
        f"fetch it on a machine with npm and registry access (`npm pack {pin.spec}`) and pass the folder "
        f"holding {pin.tarball_name} with `callibench data prepare --from DIR`"
    )
    npm = shutil.which("npm")
    if npm is None:
        raise FetchError(f"cannot fetch {pin.spec}: `npm` is not on PATH; {hint}")
    try:
        proc = subprocess.run(
            [npm, "pack", pin.spec, "--pack-destination", str(into), "--silent"],
            cwd=into,
            capture_output=True,
            text=True,
            timeout=600,
        )
    except subprocess.TimeoutExpired as e:
        raise FetchError(f"cannot fetch {pin.spec}: `npm pack` timed out (offline registry?); {hint}") from e
    out = into / pin.tarball_name
    if proc.returncode != 0 or not out.is_file():
        err = (proc.stderr or proc.stdout).strip().splitlines()
        last = err[-1] if err else f"exit status {proc.returncode}"
        raise FetchError(f"cannot fetch {pin.spec}: `npm pack` failed ({last}); {hint}")
    return out


def _obtain_tarball(pin: PackagePin, data: Path, from_dir: Path | None) -> Path:
    """A verified tarball of ``pin`` in ``<data>/tarballs``: the cached one if its checksum is
    right, else copied from ``from_dir`` or fetched with npm, then checked and renamed in."""
    tdir = data / "tarballs"
    tdir.mkdir(parents=True, exist_ok=True)
    cached = tdir / pin.tarball_name
    if cached.is_file():
        if sha512_integrity(cached) == pin.integrity:
            return cached
        cached.unlink()  # corrupt or replaced: fetch it again
    with tempfile.TemporaryDirectory(dir=tdir, prefix=".fetch-") as tmp:
        tmp_p = Path(tmp)
        if from_dir is not None:
            src = Path(from_dir) / pin.tarball_name
            if not src.is_file():
                raise FetchError(
                    f"cannot find {pin.tarball_name} for {pin.spec} in {from_dir}; "
                    f"create it with `npm pack {pin.spec}` and put it there"
                )
            got = tmp_p / pin.tarball_name
            shutil.copyfile(src, got)
            where = str(src)
        else:
            got = _npm_pack(pin, tmp_p)
            where = f"npm pack {pin.spec}"
        actual = sha512_integrity(got)
        if actual != pin.integrity:
            raise FetchError(
                f"integrity mismatch for {pin.spec} from {where}: expected {pin.integrity}, got {actual}; "
                "the tarball is not the pinned release"
            )
        os.replace(got, cached)
    return cached


def ensure_package(
    pin: PackagePin,
    data: str | os.PathLike[str] | None = None,
    *,
    from_dir: str | os.PathLike[str] | None = None,
    verify: bool = True,
    progress: bool = False,
) -> tuple[Path, bool]:
    """Make sure ``pin`` is fetched, verified and extracted under the data directory.

    With ``verify`` every cached file is re-hashed against the manifest (a damaged entry is
    rebuilt from its tarball; a damaged tarball is fetched again); without it a present
    manifest with the pinned integrity is trusted (the fast path loaders use).

    Returns (package folder, whether anything was done).
    """
    root = data_dir(data)
    pkg = package_dir(pin, root)
    if _manifest_ok(pkg, pin, full=verify):
        return pkg, False
    tarball = _obtain_tarball(pin, root, Path(from_dir) if from_dir is not None else None)
    parent = pkg.parent
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=parent, prefix=f".{pin.dir_name}.tmp-"))
    try:
        files = safe_extract(tarball, tmp / "p", progress=progress, desc=f"extract {pin.spec}")
        man = {"spec": pin.spec, "integrity": pin.integrity, "licence": pin.licence, "files": files}
        (tmp / "p" / MANIFEST).write_text(json.dumps(man, ensure_ascii=False), "utf-8")
        if pkg.exists():
            # Move the stale entry aside first so the final rename is a single step.
            stale = Path(tempfile.mkdtemp(dir=parent, prefix=f".{pin.dir_name}.old-"))
            os.replace(pkg, stale / "p")
            shutil.rmtree(stale, ignore_errors=True)
        os.replace(tmp / "p", pkg)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return pkg, True


def prepare_packages(
    data: str | os.PathLike[str] | None = None,
    *,
    from_dir: str | os.PathLike[str] | None = None,
    pins: Iterable[PackagePin] = PINS,
    progress: bool = True,
) -> dict[str, bool]:
    """Fetch, verify and extract every pinned package. Returns {spec: whether it was (re)built}."""
    from tqdm import tqdm

    pins = list(pins)
    done: dict[str, bool] = {}
    for pin in tqdm(pins, desc="packages", unit="pkg", disable=not progress):
        _, did = ensure_package(pin, data, from_dir=from_dir, verify=True, progress=progress)
        done[pin.spec] = did
    return done
