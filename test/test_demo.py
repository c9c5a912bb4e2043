"""``make demo`` (``python -m fpm_guard.ros.demo``): the real node, the real client."""

import re
import subprocess
import sys

from fpm_guard.ros.client import ros_environment

#: A row of the demo's table: number, command, verdict, |det J_n|,
#: distance and the note (the rest of the line).
ROW = re.compile(r'^ *(\d+)  (.{16})(\S+) +(\S+) +(\S+)  ?(.*)$')


def test_the_demo_runs_and_prints_every_note_whole():
    done = subprocess.run([sys.executable, '-m', 'fpm_guard.ros.demo'],
                          env=ros_environment(), capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    rows = [m.groups() for m in map(ROW.match, done.stdout.splitlines())
            if m]
    assert [int(r[0]) for r in rows] == list(range(1, 44))
    notes = {}
    for _, _, verdict, _, _, note in rows:
        notes.setdefault(verdict, []).append(note)
    # each note as the status gave it: the crossing's parameter, the
    # rounding bound and the clamp's fraction at their ends (they were
    # cut at 60 characters)
    assert notes['reject_crossing'] and all(
        re.search(r'crosses det J = 0 at s = 0\.\d+$', n)
        for n in notes['reject_crossing'])
    assert notes['reject_band'] and all(
        re.search(r'rounding bound [0-9.e+-]+\)$', n)
        for n in notes['reject_band'])
    assert notes['reject_invalid'] == [
        'position: expected finite numbers, got NaN or infinity']
    [clamp] = notes['clamp']
    assert re.search(r'^fraction 0\.\d{3}; limit leg_length_max:6: .* '
                     r'clamped to s = 0\.\d+ of the step$', clamp)
    assert ('summary: 43 commands, 43 verdicts, 38 republished on '
            'pose_safe; clamp 1, flag 3, pass 34, reject_band 2, '
            'reject_crossing 2, reject_invalid 1') in done.stdout
    assert 'Traceback' not in done.stderr
