"""A pytest plugin that runs only the tests listed in a file (issue 10).

``ONLY_IDS=bench/suite_ids_5e9e968.txt PYTHONPATH=bench
PYTHONDONTWRITEBYTECODE= .venv/bin/python -m pytest -p only_ids -n 3
--dist loadgroup`` runs the tests that existed when issue 10 was filed
(``pytest --collect-only -q`` in a worktree of ``5e9e968``: 473 node ids,
469 of them still there), with today's content, as the suite-time target
counts them (``docs/performance.md``).
"""

import os


def pytest_collection_modifyitems(config, items):
    """Keep the items whose node id is listed in ``$ONLY_IDS``."""
    path = os.environ.get('ONLY_IDS')
    if not path:
        return
    with open(path, encoding='utf-8') as f:
        keep = set(f.read().split('\n'))
    config.hook.pytest_deselected(
        items=[i for i in items if i.nodeid not in keep])
    items[:] = [i for i in items if i.nodeid in keep]
