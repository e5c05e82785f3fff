"""Lock-file helpers for tools/lock.

`lockfilter.py freeze PLATFORM` filters `pip freeze --all` (stdin) into a lock (stdout). The ROS
wheels (ros-<pkg>) also register the bare Python distribution inside them (e.g. `rclpy` inside
`ros-rclpy`); those bare names are not installable on their own, so a line is dropped when a
`ros-<name>` line exists. pip is left to the venv; wheel stays (editable installs need it).

`lockfilter.py constraints [LINE_FILE] [LOCK ...]` prints a pip constraints file: every
requirement of LINE_FILE (a platform's own constraints, e.g. its numpy line), then each LOCK's
pins for the names not constrained yet, in order (so the first lock given wins).
"""
import re
import sys


def norm(name):
    """The PEP 503 normal form of a distribution name."""
    return re.sub(r'[-_.]+', '-', name).lower()


def name_of(line):
    return norm(re.split(r'[=<>!~;\[\s]', line, maxsplit=1)[0])


def requirement_lines(path):
    with open(path) as f:
        return [ln.split('#', 1)[0].strip() for ln in f if ln.split('#', 1)[0].strip()]


def freeze(platform, lines):
    names = {name_of(ln) for ln in lines}
    out = [f'# {platform} (tools/platforms.sh): the exact versions tools/bootstrap installs; pip',
           '# freeze --all of a venv built from requirements.in, filtered by tools/lockfilter.py.',
           '# Regenerate with: tools/lock']
    for ln in lines:
        name = name_of(ln)
        if name == 'pip' or (not name.startswith('ros-') and 'ros-' + name in names):
            continue
        out.append(ln)
    return out


def constraints(line_file, locks):
    out, seen = [], set()
    for path in ([line_file] if line_file else []) + locks:
        for ln in requirement_lines(path):
            if name_of(ln) not in seen:
                out.append(ln)
        seen.update(name_of(ln) for ln in out)
    return out


def main(argv):
    if len(argv) == 2 and argv[0] == 'freeze':
        lines = [ln.strip() for ln in sys.stdin if ln.strip() and not ln.startswith('#')]
        print('\n'.join(freeze(argv[1], lines)))
    elif argv and argv[0] == 'constraints':
        rest = argv[1:]
        line_file = rest.pop(0) if rest and rest[0].endswith('.constraints') else None
        print('\n'.join(constraints(line_file, rest)))
    else:
        sys.exit(__doc__)


if __name__ == '__main__':
    main(sys.argv[1:])
