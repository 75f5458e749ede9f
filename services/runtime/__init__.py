"""The node runtime every node runs on: the Zenoh session, the gated event loop, typed
inboxes and publishers, the node base class, config loading, the registry of nodes and
the supervisor of ``lfd up``.

The names most nodes need are importable from here; each lives in one module below.
"""

from services.runtime.gated_loop import GatedEventLoop, run_node
from services.runtime.node import Handler, Node, NodeConfig, Port, config_fields
from services.runtime.session import (
    DEFAULT_PORT,
    BusConfig,
    anchor_is_up,
    free_port,
    open_session,
    zenoh_config,
)
from services.runtime.streams import Counters, Delivery, FifoInbox, LatestInbox, Publisher

__all__ = [
    "DEFAULT_PORT", "BusConfig", "Counters", "Delivery", "FifoInbox", "GatedEventLoop",
    "Handler", "LatestInbox", "Node", "NodeConfig", "Port", "Publisher", "anchor_is_up",
    "config_fields", "free_port", "open_session", "run_node", "zenoh_config",
]
