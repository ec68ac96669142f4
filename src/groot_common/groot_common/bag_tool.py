"""``groot_bag``: look after recorded bags.

    groot_bag recover BAG [BAG ...]   # rebuild bags whose recorder died before closing them (no metadata.yaml)

A recorder killed outright (SIGKILL, the OOM killer, a power cut after the file system's flush) leaves its open
bag without ``metadata.yaml``, which every rosbag2 tool refuses. ``recover`` writes every complete message still
in the file into a closed bag under the same name, keeps the original as ``<name>.mcap.partial``, and — when the
episode's start event is there but its end event is not — adds an end event marked ``interrupted``, so the episode
is left out of training sets unless asked for (``groot_bag2dataset --keep-interrupted``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional, Sequence

from groot_common import topics
from groot_common.bags import BagError, recover_bag

EPISODE_TOPIC = topics.EPISODE.name


def command_recover(args) -> int:
    failures = 0
    for bag in args.bags:
        try:
            recovery = recover_bag(bag, EPISODE_TOPIC)
        except BagError as error:
            print(f"groot_bag: {error}", file=sys.stderr)
            failures += 1
            continue
        per_topic = ", ".join(f"{t} {n}" for t, n in sorted(recovery.topics.items()))
        print(f"{bag}: recovered {recovery.messages} messages ({per_topic}); {recovery.lost_bytes} bytes cut off at "
              f"the end; original kept as {recovery.partial.name}"
              + ("; episode marked interrupted" if recovery.marked_interrupted else ""))
    return 1 if failures else 0


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(prog="groot_bag", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    recover = sub.add_parser("recover", help="rebuild bags whose recorder died before closing them")
    recover.add_argument("bags", nargs="+", type=Path)
    args = parser.parse_args(argv)
    sys.exit({"recover": command_recover}[args.command](args))


if __name__ == "__main__":
    main()
