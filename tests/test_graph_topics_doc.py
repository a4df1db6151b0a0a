"""docs/topics.md holds the contract tables exactly as contract.py defines them.

The tables between the GENERATED markers of docs/topics.md are produced by
:func:`contract_tables`; to refresh them after a change of contract.py run::

    .venv/bin/python tests/test_graph_topics_doc.py
"""

import sys
from pathlib import Path

from hoist_msgs_py import contract

DOC = Path(__file__).resolve().parents[1] / 'docs' / 'topics.md'
BEGIN = '<!-- BEGIN GENERATED from hoist_msgs_py/contract.py by tests/test_graph_topics_doc.py -->'
END = '<!-- END GENERATED -->'


def _qos(spec: contract.QosSpec) -> str:
    return f'{spec.reliability}, {spec.durability}, depth {spec.depth}'


def contract_tables() -> str:
    """Return the Markdown tables of the contract (topics, then channels per record topic)."""
    ns = contract.DEFAULT_NAMESPACE
    lines = [f'Namespace `{ns}` (relative names resolve in it). Sample period '
             f'{contract.SAMPLE_PERIOD_S * 1e3:g} ms.', '',
             '| Topic (resolved) | Type | Published by | QoS | What |',
             '|---|---|---|---|---|']
    for full, t in contract.topics_by_name(ns).items():
        lines.append(f'| `{full}` | `{t.msg_type}` | {t.publisher} | {_qos(t.qos)} | '
                     f'{t.description} |')
    lines += ['', 'The typed graph API: what programs learn from the nodes (latched, not '
              'recorded).', '', '| Topic (resolved) | Type | Published by | QoS | What |',
              '|---|---|---|---|---|']
    for t in contract.FACT_TOPICS:
        lines.append(f'| `{contract.resolve(t.name, ns)}` | `{t.msg_type}` | {t.publisher} | '
                     f'{_qos(t.qos)} | {t.description} |')
    lines += ['', '| Service (resolved) | Type | Served by | What |', '|---|---|---|---|']
    for sv in contract.SERVICES:
        lines.append(f'| `{contract.resolve(sv.name, ns)}` | `{sv.srv_type}` | {sv.server} | '
                     f'{sv.description} |')
    for t in contract.RECORD_TOPICS + tuple(f for f in contract.FACT_TOPICS if f.channels):
        lines += ['', f'### `{t.name}`', '', t.description, '',
                  '| Index | `name[i]` | Unit | Meaning |', '|---|---|---|---|']
        for i, c in enumerate(t.channels):
            lines.append(f'| {i} | `{c.name}` | {c.unit} | {c.description} |')
    lines += ['', f'`{contract.HoistPhase.__name__}` codes: '
              + ', '.join(f'{p.value} = {p.name.lower()}' for p in contract.HoistPhase) + '.']
    return '\n'.join(lines)


def generated_section(text: str) -> str:
    assert BEGIN in text and END in text, f'{DOC} lacks the GENERATED markers'
    return text.split(BEGIN, 1)[1].split(END, 1)[0].strip('\n')


def test_topics_doc_matches_contract():
    assert generated_section(DOC.read_text()) == contract_tables(), (
        'docs/topics.md is out of date: run .venv/bin/python tests/test_graph_topics_doc.py')


if __name__ == '__main__':
    text = DOC.read_text()
    head, rest = text.split(BEGIN, 1)
    tail = rest.split(END, 1)[1]
    DOC.write_text(f'{head}{BEGIN}\n{contract_tables()}\n{END}{tail}')
    print(f'rewrote the generated tables of {DOC}', file=sys.stderr)
