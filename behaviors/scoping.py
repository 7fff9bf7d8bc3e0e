"""One blackboard namespace per component in a board job's tree, by py_trees' own key remapping.

The leaves keep their plain keys (`/cycle/attempts`); each client of a component's subtree is
remapped so that those keys are stored under the component (`/led/cycle/attempts`), and the same
cycle subtree serves every component of a board without one component reading another's cycle."""

from __future__ import annotations

import py_trees
from py_trees.behaviour import Behaviour
from py_trees.common import Access

from behaviors import keys


def scope_to_component(subtree: Behaviour, component: str) -> Behaviour:
    """Remap every blackboard key that the subtree's behaviours registered into `component`'s namespace."""
    for node in subtree.iterate():
        for client in node.blackboards:
            _remap(client, component)
    return subtree


def _remap(client: py_trees.blackboard.Client, component: str) -> None:
    registered = [(key, Access.EXCLUSIVE_WRITE) for key in client.exclusive]
    registered += [(key, Access.WRITE) for key in client.write - client.exclusive]
    registered += [(key, Access.READ) for key in client.read - client.write - client.exclusive]
    for key, access in registered:
        if client.remappings.get(key, key) != key:
            continue  # already scoped
        client.unregister_key(key, clear=False)
        client.register_key(key, access=access, remap_to=keys.component_key(key, component))


def cycle_client(name: str, component: str | None = None) -> py_trees.blackboard.Client:
    """A client with write access to one component's cycle keys (all of them, plus ON_BOARD)."""
    client = py_trees.blackboard.Client(name=name)
    for key in [*keys.CYCLE_KEYS_WITH_DEFAULTS, keys.ON_BOARD]:
        client.register_key(key, access=Access.WRITE, remap_to=keys.component_key(key, component))
    return client
