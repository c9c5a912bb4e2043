"""Run the guard node of another source tree (a before/after baseline).

Usage: ``python bench/tree_node.py TREE [--ros-args ...]``: ``TREE`` is a
checkout of this repository (e.g. ``git worktree add /tmp/old <commit>``);
its ``fpm_guard`` is imported instead of the installed one, with the same
interpreter, so that ``bench/node.py --baseline-tree TREE`` measures the
old and the new guard in one sitting.
"""

import sys


def main():
    """Import ``fpm_guard`` from ``sys.argv[1]`` and run its node."""
    tree = sys.argv.pop(1)
    # The editable install's finder would win over sys.path: drop it.
    sys.meta_path[:] = [f for f in sys.meta_path
                        if 'editable' not in getattr(f, '__module__', '')]
    sys.path.insert(0, tree)
    from fpm_guard.ros.node import main as node_main
    return node_main()


if __name__ == '__main__':
    sys.exit(main())
