"""The README's topic table, generated from the graph's declaration (:mod:`cartpend_ros.core.
topology`): ``python scripts/update_readme.py``."""

from __future__ import annotations

from cartpend_ros.core.topology import GRAPH_NODES, NODES, TOPICS, W_HAT, Graph, Topic, node


def _short_type(t: Topic) -> str:
    pkg, _, name = t.type.split('/')
    return f'{pkg}/{name}' + (' (labelled)' if t.layout is not None and t.layout.labelled
                              else '')


def _content(t: Topic) -> str:
    if t.layout is None or not t.layout.labelled:
        return t.doc
    labels = ', '.join('w_hat_1 … w_hat_n' if lab == W_HAT else lab for lab in t.layout.names)
    return f'[{labels}]: {t.doc}'


def _optional_outside(t: Topic) -> bool:
    """Whether an outside node in ``t``'s publisher's seat may leave ``t`` out."""
    return Graph.of(external=[p for p in t.publishers if node(p).contract]).optional(t)


def topic_table() -> str:
    """The README's topic table (Markdown), generated from :data:`TOPICS`."""
    label = {n.name: n.label for n in NODES}
    rows = ['| topic | type | QoS | from → to | per step | content |',
            '|---|---|---|---|---|---|']
    for t in TOPICS:
        pubs = ('every node' if t.publishers == GRAPH_NODES
                else ', '.join(label[p] for p in t.publishers))
        if t.standin is not None:
            pubs += f' (or {label[t.standin]}, for an outside one)'
        subs = ('every node' if t.subscribers == GRAPH_NODES
                else ', '.join(label[s] for s in t.subscribers) or 'bag')
        qos = t.qos.describe() if t.qos is not None else '—'
        opt = ' (optional outside)' if _optional_outside(t) else ''
        rows.append(f'| `{t.name}` | {_short_type(t)} | {qos} | {pubs} → {subs} | '
                    f'{"yes" if t.kind == "step" else "no"}{opt} | {_content(t)} |')
    return '\n'.join(rows) + '\n'
