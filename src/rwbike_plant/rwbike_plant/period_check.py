"""The lockstep plant's start-up check that the controller runs on the same control period.

In lockstep the plant integrates one period per command and the controller ticks once per
period of its own: the two ``control_period_s`` (one parameter, one default:
:data:`rwbike_msgs_py.timing.CONTROL_PERIOD_S`) must be equal, or every command is answered
for the wrong period. Before its first period the plant (:mod:`rwbike_plant.sim_node`) asks
every node that publishes ``motor/voltage_cmd`` for its ``control_period_s``
(``rcl_interfaces/GetParameters``, a service every rclpy node offers) and does not start on
a different value: it says so in its log and its diagnostics, and waits for a controller
that agrees (``docs/nodes.md``, "plant"). A publisher without the parameter (a test, another
tool) or that does not answer within :data:`ANSWER_WAIT_S` cannot tell: it is not checked.
"""

from __future__ import annotations

import math

from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import GetParameters
from rclpy.node import Node

from rwbike_msgs_py.timing import CONTROL_PERIOD_PARAM

#: How long (wall clock, s) a commanding node may take to answer before it is let be.
ANSWER_WAIT_S = 5.0
#: The node name rmw reports for an endpoint whose node the graph does not know.
UNKNOWN_NODE_NAME = '_NODE_NAME_UNKNOWN_'


class _Question:
    """One node asked for its period: the client, the call, the answer (None: waiting)."""

    def __init__(self, client, since_s: float):
        self.client = client
        self.since_s = since_s
        self.future = None
        self.period_s: float | None = None   # the answer; nan when it cannot tell
        self.done = False


class PeriodCheck:
    """Asks the nodes publishing the command topic for their ``control_period_s``.

    Parameters
    ----------
    node : rclpy.node.Node
        The plant (its executor spins the service clients).
    command_topic : str
        The fully resolved command topic (the plant's subscription's ``topic_name``).
    period_s : float
        The plant's own ``control_period_s``.
    """

    def __init__(self, node: Node, command_topic: str, period_s: float):
        self._node = node
        self._topic = command_topic
        self.period_s = float(period_s)
        self._asked: dict[str, _Question] = {}
        self._since_s: float | None = None

    def poll(self, now_s: float) -> str | None:
        """Ask new publishers, collect answers (non-blocking).

        Returns
        -------
        str or None
            None while an answer is awaited; '' when every publisher agrees or cannot
            tell; else a message naming the node, both periods and the fix.
        """
        if self._since_s is None:
            self._since_s = now_s
        for info in self._node.get_publishers_info_by_topic(self._topic):
            if info.node_name == UNKNOWN_NODE_NAME:
                # The graph has the endpoint but not (or no longer) its node: a node still
                # being discovered (asked on a later poll, by name) or one that has just
                # gone. Its parameter service cannot be named, so it is not waited for.
                continue
            name = f'{info.node_namespace.rstrip("/")}/{info.node_name}'
            if name not in self._asked:
                client = self._node.create_client(GetParameters, f'{name}/get_parameters')
                self._asked[name] = _Question(client, now_s)
        if not self._asked:   # not on the graph yet (or not a node that can tell)
            return None if now_s - self._since_s <= ANSWER_WAIT_S else ''
        waiting = False
        for question in self._asked.values():
            if not question.done:
                waiting |= not self._ask(question, now_s)
        if waiting:
            return None
        wrong = {name: q.period_s for name, q in self._asked.items()
                 if not math.isnan(q.period_s) and abs(q.period_s - self.period_s) > 1e-12}
        return '; '.join(
            f'{name} runs on {CONTROL_PERIOD_PARAM} = {theirs:g} s, this plant on '
            f'{self.period_s:g} s: lockstep answers one command per period, so both need '
            f'the same value (set -p {CONTROL_PERIOD_PARAM}:=... on both; the default is the '
            f'same on both)' for name, theirs in wrong.items())

    def _ask(self, question: _Question, now_s: float) -> bool:
        """Advance one question; True once it has its answer."""
        client = question.client
        if question.future is None and client.service_is_ready():
            question.future = client.call_async(GetParameters.Request(names=[CONTROL_PERIOD_PARAM]))
        if question.future is not None and question.future.done():
            response = question.future.result()
            values = response.values if response is not None else []
            known = values and values[0].type == ParameterType.PARAMETER_DOUBLE
            question.period_s = values[0].double_value if known else math.nan
        elif now_s - question.since_s > ANSWER_WAIT_S:
            question.period_s = math.nan   # no answer: cannot tell
        else:
            return False
        question.done = True
        self._node.destroy_client(client)
        return True

    def forget(self) -> None:
        """The controller left the graph: ask again whoever comes next."""
        for question in self._asked.values():
            if not question.done:
                self._node.destroy_client(question.client)
        self._asked.clear()
        self._since_s = None
