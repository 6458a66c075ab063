"""The roadmap's GraphML, written directly: the file ``networkx.write_graphml`` writes, faster.

The planner saves the roadmap after every change it learns. Through networkx (an ElementTree of
every node, edge and datum, then serialised) a save of the apartment's 4,760 edges took about
100 ms, 2-3 % of a tour's wall time; this writer formats the same document as one string, in
a tenth of that. The file is the same: the keys, their ids and types, the order of nodes,
edges and data, the number formats (``repr`` of a float, so every value reads back exactly),
and it is read back with ``networkx.read_graphml`` as before
(``tests/test_roadmap_store.py`` compares the two writers' graphs after reading).

Only the attribute types the roadmap uses are written: ``str``, ``bool``, ``int`` and
``float`` (graph, node and edge attributes alike); any other is a ``TypeError``.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any
from xml.sax.saxutils import escape

import networkx as nx

HEADER = (
    "<?xml version='1.0' encoding='utf-8'?>\n"
    '<graphml xmlns="http://graphml.graphdrawing.org/xmlns" '
    'xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" '
    'xsi:schemaLocation="http://graphml.graphdrawing.org/xmlns '
    'http://graphml.graphdrawing.org/xmlns/1.0/graphml.xsd">\n'
)


def _type_name(value: Any) -> str:
    if isinstance(value, bool):  # before int: a bool is an int
        return "boolean"
    if isinstance(value, int):
        return "long"
    if isinstance(value, float):
        return "double"
    if isinstance(value, str):
        return "string"
    raise TypeError(f"GraphML attribute of type {type(value).__name__} ({value!r}) is not written")


def _text(value: Any) -> str:
    return escape(value) if isinstance(value, str) else str(value)


def graphml_text(graph: nx.Graph) -> str:
    """The GraphML document ``networkx.write_graphml(graph)`` writes, for an undirected graph
    whose attributes are str, bool, int or float."""
    if graph.is_directed() or graph.is_multigraph():
        raise TypeError("graphml_text writes undirected simple graphs only")
    keys: dict[tuple[str, str], str] = {}  # (for, name) -> "d<i>", in networkx's order
    types: dict[tuple[str, str], str] = {}

    def key(scope: str, name: str, value: Any) -> str:
        kind = _type_name(value)
        found = keys.get((scope, name))
        if found is None:
            found = keys[(scope, name)] = f"d{len(keys)}"
            types[(scope, name)] = kind
        elif types[(scope, name)] != kind:
            raise TypeError(f"{scope} attribute {name!r} is both {types[(scope, name)]} and {kind}")
        return found

    # networkx numbers the keys as it meets them: graph data first, then each node's, then
    # each edge's, and writes the key list in reverse
    graph_data = [(key("graph", name, value), value) for name, value in graph.graph.items()]
    lines: list[str] = []
    for node, data in graph.nodes(data=True):
        lines.append(f'    <node id="{_text(node)}">\n')
        lines.extend(_data(key, "node", data.items()))
        lines.append("    </node>\n")
    for u, v, data in graph.edges(data=True):
        lines.append(f'    <edge source="{_text(u)}" target="{_text(v)}">\n')
        lines.extend(_data(key, "edge", data.items()))
        lines.append("    </edge>\n")
    lines.extend(f'    <data key="{k}">{_text(value)}</data>\n' for k, value in graph_data)
    declared = [
        f'  <key id="{kid}" for="{scope}" attr.name="{escape(name, {chr(34): "&quot;"})}" '
        f'attr.type="{types[(scope, name)]}" />\n'
        for (scope, name), kid in reversed(keys.items())
    ]
    return "".join(
        [HEADER, *declared, '  <graph edgedefault="undirected">\n', *lines, "  </graph>\n</graphml>\n"]
    )


def _data(key: Any, scope: str, items: Iterable[tuple[str, Any]]) -> list[str]:
    return [f'      <data key="{key(scope, name, value)}">{_text(value)}</data>\n' for name, value in items]
