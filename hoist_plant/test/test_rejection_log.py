"""The summary of refused commands: one WARN line per period, counts since the last one."""

from hoist_plant.rejection_log import RejectionLog


class Log:
    def __init__(self):
        self.lines = []

    def warning(self, text):
        self.lines.append(text)


def test_one_line_at_once_then_one_per_period_with_the_counts_since_the_last():
    t = [0.0]
    log = Log()
    rej = RejectionLog(lambda: t[0], log, period_s=1.0)
    rej.note('future', 'command stamped 900 (rig at sample 3)')
    assert log.lines == ['valve commands: 1 refused (1 future); newest: future: command '
                         'stamped 900 (rig at sample 3)']
    for i in range(9):
        t[0] += 0.1
        rej.note(('stale', 'clamped', 'non-finite')[i % 3], f'command {i}')
    assert len(log.lines) == 1
    t[0] = 1.0
    rej.flush()
    assert log.lines[1] == ('valve commands in the last 1.0 s: 6 refused (3 non-finite, '
                            '3 stale), 3 clamped; newest: non-finite: command 8')
    t[0] = 5.0
    rej.flush()                                     # nothing new: nothing said
    assert len(log.lines) == 2
