"""Generated C compiled once into a cached shared library (no CasADi, no ROS).

The compiled NMPC variant (``rti_c``, :mod:`.rti`) hands this module the C source that
CasADi generated for its QP data and a manifest of what the source was made from (model
parameters, horizon, weights, period, CasADi version). The library is built with the
system C compiler (``$CC``, else ``cc`` on ``PATH``) into a cache outside the source tree,
``$RWBIKE_CACHE_DIR/compiled`` if that is set, else ``$XDG_CACHE_HOME/rwbike/compiled``
(else ``~/.cache/rwbike/compiled``), in a folder named
by a hash of the manifest, the source, the compiler and its flags: a change of any of them
gives another folder (a rebuild); the same inputs reuse the library built before. Each
folder keeps the source and ``manifest.json`` beside the library, for inspection.

Builds are atomic (compiled to a temporary name in the folder, then renamed), so processes
that build the same library at once do not see a half-written file. Without a compiler,
or when it fails, :class:`BuildError` (a ``ValueError``) says why.
"""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

#: Flags of every build: an optimised position-independent shared library.
COMPILER_FLAGS = ('-O2', '-shared', '-fPIC')
#: Longest a compilation may take (s); the biggest (N = 50) takes a few seconds.
BUILD_TIMEOUT_S = 600.0
#: Bumped when the layout of a cache folder changes.
CACHE_FORMAT = 1


class BuildError(ValueError):
    """A compiled variant cannot be built here; the message says why."""


@dataclass(frozen=True)
class SharedLibrary:
    """A compiled library in the cache.

    Attributes
    ----------
    path : pathlib.Path
        The ``.so`` file.
    key : str
        The hash naming its cache folder.
    built : bool
        True when this call compiled it, False when it was already in the cache.
    """

    path: Path
    key: str
    built: bool


def compiler_command() -> list[str]:
    """The compiler command: ``$CC`` split as a shell would (may carry flags), else ``cc``."""
    return shlex.split(os.environ.get('CC', '').strip() or 'cc')


def compiler_problem() -> str:
    """Why no C compiler can be run, found without running one; '' when one is there."""
    command = compiler_command()
    cc = os.environ.get('CC', '').strip()
    origin = f'from CC={cc!r}' if cc else 'CC is not set'
    if shutil.which(command[0]) is None:
        return (f'no C compiler: {command[0]!r} not found ({origin}; '
                f'PATH={os.environ.get("PATH", "")!r})')
    return ''


def cache_root() -> Path:
    """Where the compiled libraries are kept (created on the first build)."""
    own = os.environ.get('RWBIKE_CACHE_DIR', '').strip()
    if own:
        return Path(own) / 'compiled'
    base = os.environ.get('XDG_CACHE_HOME', '').strip()
    return (Path(base) if base else Path.home() / '.cache') / 'rwbike' / 'compiled'


def cache_key(name: str, source: str, manifest: dict) -> str:
    """The hash naming the cache folder of ``source`` built from ``manifest``."""
    command = compiler_command()
    described = {
        'format': CACHE_FORMAT, 'name': name, 'manifest': manifest,
        'source_sha256': hashlib.sha256(source.encode()).hexdigest(),
        'compiler': [shutil.which(command[0]) or command[0], *command[1:]],
        'flags': list(COMPILER_FLAGS),
    }
    text = json.dumps(described, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def shared_library(name: str, source: str, manifest: dict) -> SharedLibrary:
    """The compiled library of ``source``, built into the cache unless it is there already.

    Parameters
    ----------
    name : str
        Base name of the files (``<name>.c``, ``lib<name>.so``); a C identifier.
    source : str
        The C source.
    manifest : dict
        What the source was made from (JSON-serialisable); part of the cache key and
        written to ``manifest.json``.

    Returns
    -------
    SharedLibrary

    Raises
    ------
    BuildError
        No compiler, a compiler that fails or times out, or a cache folder that cannot be
        written; the message names the cause.
    """
    problem = compiler_problem()
    if problem:
        raise BuildError(problem)
    key = cache_key(name, source, manifest)
    folder = cache_root() / f'{name}-{key}'
    library = folder / f'lib{name}.so'
    if library.is_file():
        return SharedLibrary(path=library, key=key, built=False)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        _write_atomically(folder / f'{name}.c', source)
        _write_atomically(folder / 'manifest.json',
                          json.dumps(manifest, indent=1, sort_keys=True, default=str) + '\n')
        handle, partial = tempfile.mkstemp(dir=folder, prefix=f'.lib{name}-', suffix='.so')
        os.close(handle)
    except OSError as exc:
        raise BuildError(f'cannot write the build cache {folder}: {exc}') from None
    command = [*compiler_command(), *COMPILER_FLAGS, '-o', partial, str(folder / f'{name}.c')]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S,
                              stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        _remove(partial)
        raise BuildError(f'the C compiler took longer than {BUILD_TIMEOUT_S:g} s: '
                         f'{shlex.join(command)}') from None
    except OSError as exc:
        _remove(partial)
        raise BuildError(f'the C compiler could not be run ({shlex.join(command)}): '
                         f'{exc}') from None
    if done.returncode != 0 or os.path.getsize(partial) == 0:
        _remove(partial)
        said = (done.stderr or done.stdout).strip().splitlines()[-5:]
        what = (f'failed (exit status {done.returncode})' if done.returncode != 0
                else 'wrote no library')
        raise BuildError(f'the C compiler {what}: {shlex.join(command)}'
                         + (': ' + ' | '.join(said) if said else ''))
    os.replace(partial, library)
    return SharedLibrary(path=library, key=key, built=True)


def _write_atomically(path: Path, text: str) -> None:
    handle, partial = tempfile.mkstemp(dir=path.parent, prefix=f'.{path.name}-')
    with os.fdopen(handle, 'w') as out:
        out.write(text)
    os.replace(partial, path)


def _remove(path: str) -> None:
    try:
        os.remove(path)
    except OSError:
        pass
