"""The fake autopilot's MAVLink dialect: pymavlink's ``common`` plus the messages PX4 v1.16 streams that it lacks.

pymavlink 2.4.50's bundled ``common`` lacks ESC_INFO (290), ESC_STATUS (291), LINK_NODE_STATUS (8),
TIME_ESTIMATE_TO_TARGET (380), CURRENT_EVENT_SEQUENCE (411) and CURRENT_MODE (436) (their layouts, and so their
CRC_EXTRA, are PX4's); it already has ACTUATOR_OUTPUT_STATUS, EXTENDED_SYS_STATE, AUTOPILOT_VERSION ... We ship
``_dialect/companion_px4.xml`` and generate the Python module with pymavlink's mavgen on first use, into a cache
directory keyed by a hash of the inputs, so a fresh checkout works and an upgraded pymavlink regenerates. Generation
writes to a temporary file in the cache directory and renames it into place, so two processes generating at once
both end up importing a complete file.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import logging
import os
import sys
import tempfile
from pathlib import Path
from types import ModuleType

from companion.errors import CompanionError

log = logging.getLogger(__name__)

XML_PATH = Path(__file__).resolve().parent / "_dialect" / "companion_px4.xml"
_PACKAGE_CACHE = Path(__file__).resolve().parent / "_dialect" / "generated"
_MODULE_PREFIX = "companion_px4_"
ENV_CACHE_DIR = "COMPANION_DIALECT_DIR"
_CURRENT = _MODULE_PREFIX + "current"  # sys.modules alias of the dialect last loaded, with its inputs' signature
_SIGNATURE_ATTR = "_companion_inputs"


class DialectError(CompanionError):
    """The dialect could not be generated or imported."""


def _pymavlink_dir() -> Path:
    spec = importlib.util.find_spec("pymavlink")
    if spec is None or spec.origin is None:
        raise DialectError("pymavlink is not installed")
    return Path(spec.origin).resolve().parent


def _common_xml() -> Path:
    path = _pymavlink_dir() / "dialects" / "v20" / "common.xml"
    if not path.exists():
        raise DialectError(f"pymavlink's common.xml not found at {path}")
    return path


def _inputs() -> list[Path]:
    """Everything the generated code depends on: our XML, pymavlink's XMLs and its generator."""
    base = _pymavlink_dir()
    xmls = [base / "dialects" / "v20" / name for name in ("common.xml", "standard.xml", "minimal.xml")]
    return [XML_PATH, *(p for p in xmls if p.exists()), base / "generator" / "mavgen_python.py"]


def _cache_key(inputs: list[Path]) -> str:
    """Hash of the inputs' contents."""
    h = hashlib.sha256()
    for p in inputs:
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _signature(inputs: list[Path]) -> tuple[tuple[str, int, int], ...]:
    """The inputs' paths, sizes and modification times: unchanged, the hash is too."""
    return tuple((str(p), st.st_size, st.st_mtime_ns) for p in inputs for st in (p.stat(),))


def _writable_dir(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(path, os.W_OK | os.X_OK)


def cache_dir() -> Path:
    """Where generated modules live: $COMPANION_DIALECT_DIR, the user cache, the package folder, or /tmp.

    The user cache comes before the (git-ignored) package folder so that the 17k-line generated module stays
    out of the source tree that mypy and other tools walk.
    """
    candidates: list[Path] = []
    env = os.environ.get(ENV_CACHE_DIR)
    if env:
        candidates.append(Path(env))
    xdg = os.environ.get("XDG_CACHE_HOME")
    candidates.append((Path(xdg) if xdg else Path.home() / ".cache") / "companion" / "dialect")
    candidates.append(_PACKAGE_CACHE)
    candidates.append(Path(tempfile.gettempdir()) / f"companion-dialect-{os.getuid()}")
    for c in candidates:
        if _writable_dir(c):
            return c
    raise DialectError(f"no writable cache directory for the MAVLink dialect (tried {candidates})")


def _generate(target: Path) -> None:
    """Run mavgen into a temporary file next to ``target`` and rename it into place (atomic on POSIX)."""
    from pymavlink.generator import mavgen, mavparse

    with tempfile.TemporaryDirectory(dir=target.parent, prefix=".gen-") as tmp:
        xml = Path(tmp) / "companion_px4.xml"
        # mavgen resolves includes relative to the including file; an absolute path points it at pymavlink's
        text = XML_PATH.read_text(encoding="utf-8").replace(
            "<include>common.xml</include>", f"<include>{_common_xml()}</include>"
        )
        xml.write_text(text, encoding="utf-8")
        out = Path(tmp) / target.name
        opts = mavgen.Opts(str(out), wire_protocol=mavparse.PROTOCOL_2_0, language="Python3", validate=False)
        chatter = io.StringIO()
        with contextlib.redirect_stdout(chatter):  # mavgen prints every step
            ok = mavgen.mavgen(opts, [str(xml)])
        if not ok or not out.exists():
            raise DialectError(f"mavgen failed for {XML_PATH}:\n{chatter.getvalue()[-2000:]}")
        os.replace(out, target)
    log.info("generated MAVLink dialect %s", target)


def load_dialect() -> ModuleType:
    """Import (generating on first use) the dialect module; cached in ``sys.modules`` per process.

    The inputs are hashed again only when their sizes or modification times change (a fake autopilot asks for
    the dialect several times, and hashing them took a millisecond each time)."""
    current = sys.modules.get(_CURRENT)
    if current is not None:
        known: tuple[tuple[str, int, int], ...] = getattr(current, _SIGNATURE_ATTR)
        with contextlib.suppress(OSError):  # an input gone: look again
            if _signature([Path(p) for p, _, _ in known]) == known:
                return current
    inputs = _inputs()
    signature = _signature(inputs)
    name = _MODULE_PREFIX + _cache_key(inputs)
    loaded = sys.modules.get(name)
    if loaded is not None:
        _remember(loaded, signature)
        return loaded
    target = cache_dir() / f"{name}.py"
    if not target.exists():
        _generate(target)
    spec = importlib.util.spec_from_file_location(name, target)
    if spec is None or spec.loader is None:
        raise DialectError(f"cannot import {target}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as e:
        del sys.modules[name]
        raise DialectError(f"generated dialect {target} does not import: {e}") from e
    _remember(module, signature)
    return module


def _remember(module: ModuleType, signature: tuple[tuple[str, int, int], ...]) -> None:
    setattr(module, _SIGNATURE_ATTR, signature)
    sys.modules[_CURRENT] = module
