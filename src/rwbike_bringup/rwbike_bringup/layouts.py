"""The viewer layouts shipped in ``share/rwbike_bringup/layouts`` (docs/viewers.md).

- ``rwbike.foxglove.json``: a Foxglove layout (Lichtblick reads the same file). Message
  paths are ``/topic.field[...]`` with filters ``{key=="..."}``.
- ``rwbike.plotjuggler.xml``: a PlotJuggler layout. Curve names are PlotJuggler's for
  ROS 2 messages: ``<topic>/<joint>/position`` for JointState,
  ``/diagnostics/<hardware_id>/<status name>/<key>`` for DiagnosticArray, ``<topic>/data``
  for Float64; named custom series are defined in ``customMathEquations``.

Both name the topics of :mod:`rwbike_msgs_py.contract` as seen from the root namespace, and
the controller by its default node name. :func:`namespaced` moves a layout to a robot
started in a namespace (``--ros-args -r __ns:=/bike1``): the relative topics and the
controller's fully qualified name get the prefix; the global topics (``/diagnostics``,
``/clock``, ``/parameter_events``) and the node names inside status names stay.
"""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

from ament_index_python.packages import get_package_share_directory

from rwbike_msgs_py import contract

#: The layouts by viewer.
LAYOUT_FILES = {'foxglove': 'rwbike.foxglove.json', 'plotjuggler': 'rwbike.plotjuggler.xml'}

# A topic name at the start of a Foxglove message path: ends at '.', '{', '[' or the end.
_PATH_TOPIC = re.compile(r'^/[A-Za-z0-9_]+(?:/[A-Za-z0-9_]+)*')
# A ROS namespace: '/', then tokens of letters, digits and '_' (not starting with a digit).
_NAMESPACE = re.compile(r'^(/[A-Za-z_][A-Za-z0-9_]*)+$')


def layouts_dir() -> Path:
    """``share/rwbike_bringup/layouts`` of the installed package."""
    return Path(get_package_share_directory('rwbike_bringup')) / 'layouts'


def layout_path(viewer: str) -> Path:
    """The installed layout file of ``viewer`` (a key of :data:`LAYOUT_FILES`)."""
    if viewer not in LAYOUT_FILES:
        raise ValueError(f'unknown viewer {viewer!r}; allowed: {sorted(LAYOUT_FILES)}')
    return layouts_dir() / LAYOUT_FILES[viewer]


def contract_topics() -> set[str]:
    """Every topic of the contract, as seen from the root namespace (leading '/')."""
    names = [getattr(contract, n) for n in dir(contract) if n.endswith('_TOPIC')]
    return {n if n.startswith('/') else '/' + n for n in names}


def foxglove_topics(layout: dict) -> set[str]:
    """The topics a Foxglove layout's panels read (message paths and topic settings).

    Raises
    ------
    ValueError
        If the layout has no ``configById`` or a message path does not start with a topic.
    """
    try:
        panels = layout['configById'].values()
    except (KeyError, AttributeError, TypeError):
        raise ValueError('a Foxglove layout needs a "configById" object of panels') from None
    paths = []
    for config in panels:
        paths += [p['value'] for p in config.get('paths', [])]
        paths += [config[k] for k in ('topicPath', 'topicToRender') if config.get(k)]
    topics = set()
    for path in paths:
        if _is_number(path):  # a Plot reference line
            continue
        match = _PATH_TOPIC.match(path)
        if match is None:
            raise ValueError(f'message path {path!r} does not start with a topic')
        topics.add(match.group(0))
    return topics


def plotjuggler_series(root: ET.Element) -> tuple[set[str], set[str]]:
    """The series a PlotJuggler layout plots: ``(curve names, custom series names)``.

    Curve names include those of XY curves (``curve_x``, ``curve_y``) and the sources of the
    custom series.
    """
    custom = {s.get('name') for s in root.iter('snippet')}
    names = set()
    for curve in root.iter('curve'):
        names |= {curve.get(k) for k in ('name', 'curve_x', 'curve_y') if curve.get(k)}
    for snippet in root.iter('snippet'):
        names |= {e.text.strip() for e in snippet.iter('linked_source') if e.text}
        for extra in snippet.iter('additional_sources'):
            names |= {e.text.strip() for e in extra if e.text}
    return names, custom


def topic_of_series(name: str, topics: set[str]) -> str | None:
    """The topic of ``topics`` a PlotJuggler series belongs to (the longest prefix), or None."""
    owners = [t for t in topics if name.startswith(t + '/')]
    return max(owners, key=len) if owners else None


def check_namespace(namespace: str) -> str:
    """Return ``namespace`` if it is an absolute ROS namespace (``/bike1``); else ValueError."""
    if not isinstance(namespace, str) or not _NAMESPACE.match(namespace):
        raise ValueError(f'namespace must be absolute, like /bike1 or /lab/bike1 (letters, '
                         f'digits, _; no trailing /), got {namespace!r}')
    return namespace


def namespaced(text: str, namespace: str) -> str:
    """A layout's text for a graph started in ``namespace`` (either viewer's format).

    The contract's relative topics become ``<namespace>/<topic>`` and the controller's fully
    qualified name ``<namespace>/controller``; everything else is left as it is.
    """
    ns = check_namespace(namespace)
    # Longest first: imu/data_raw before imu/data.
    relative = sorted(('/' + t for t in _relative_topics()), key=len, reverse=True)
    topic = re.compile(r'(?<=["\'>=])(' + '|'.join(map(re.escape, relative))
                       + r')(?=[./{\["\'<\\]|$)')
    text = topic.sub(lambda m: ns + m.group(1), text)
    node = re.compile(r'(?<=["/])/' + re.escape(contract.CONTROLLER_NODE) + r'(?=["/\\])')
    return node.sub(ns + '/' + contract.CONTROLLER_NODE, text)


def read_layout(viewer: str, namespace: str | None = None) -> str:
    """The installed layout of ``viewer`` as text, moved to ``namespace`` if given."""
    text = layout_path(viewer).read_text(encoding='utf-8')
    return text if namespace is None else namespaced(text, namespace)


def parse(viewer: str, text: str):
    """Parse a layout's text: a dict (Foxglove) or the root element (PlotJuggler)."""
    if viewer == 'foxglove':
        return json.loads(text)
    return ET.fromstring(text)


def _relative_topics() -> set[str]:
    return {getattr(contract, n) for n in dir(contract)
            if n.endswith('_TOPIC') and not getattr(contract, n).startswith('/')}


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
