"""``record``, ``play``, ``info`` and ``recover``: the ``ros2 bag`` verbs for machines
without the ros2 CLI. ``record`` and ``play`` run the recorder / player node in this
process with the flags as parameters (anything after ``--ros-args`` is passed on).

    record -o my_bag                      # every topic, until Ctrl-C
    record -o my_bag /photon_scan /stage/command --max-duration-s 10
    play my_bag --rate 0.5 --loop --remap /photon_scan:=/replay/photon_scan
    record -o copy & play my_bag --wait-for-subscribers 1   # a copy that misses nothing
    info my_bag
    recover my_bag                        # after the recorder was killed
    plot my_bag -o run.png                # a figure of the bag's (first) episode
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["info_main", "play_main", "plot_main", "record_main", "recover_main"]


def _split_ros_args(argv: list[str] | None) -> tuple[list[str], list[str]]:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        return argv[:i], argv[i:]
    return argv, []


def _param_args(params: dict[str, object], extra: list[str]) -> list[str]:
    out = ["--ros-args"]
    for name, value in params.items():
        if isinstance(value, bool):
            value = "true" if value else "false"
        out += ["-p", f"{name}:={value}"]
    return out + extra[1:]


def record_main(argv: list[str] | None = None) -> int:
    """``record``: run the recorder node."""
    own, ros = _split_ros_args(argv)
    p = argparse.ArgumentParser(prog="record", description="Record topics into a rosbag2 "
                                "MCAP bag (like `ros2 bag record -s mcap`).")
    p.add_argument("topics", nargs="*", help="topics to record (default: all)")
    p.add_argument("-a", "--all", action="store_true", help="record every topic (default)")
    p.add_argument("-o", "--output", default="", help="bag directory to create")
    p.add_argument("--exclude", nargs="*", default=None, help="topics never recorded")
    p.add_argument("--max-duration-s", type=float, default=0.0,
                   help="stop after this long, s (0: until Ctrl-C)")
    p.add_argument("--chunk-interval-s", type=float, default=0.5,
                   help="close a chunk at this age: at most this much is lost on SIGKILL")
    p.add_argument("--compression", choices=("none", "zstd", "lz4"), default="none")
    p.add_argument("--fsync", action="store_true", help="fsync every chunk")
    p.add_argument("--use-sim-time", action="store_true",
                   help="stamp messages with /clock instead of the system clock")
    a = p.parse_args(own)
    if a.all and a.topics:
        p.error("give topics or --all, not both")
    params: dict[str, object] = {"max_duration_s": float(a.max_duration_s),
                                 "chunk_interval_s": float(a.chunk_interval_s),
                                 "compression": a.compression, "fsync": a.fsync}
    if a.output:
        params["output"] = a.output
    if a.topics:
        params["topics"] = ",".join(a.topics)
    if a.exclude is not None:
        params["exclude_topics"] = ",".join(a.exclude) or ","
    if a.use_sim_time:
        params["use_sim_time"] = True
    from .recorder_node import main

    main(_param_args(params, ros))
    return 0


def play_main(argv: list[str] | None = None) -> int:
    """``play``: run the player node."""
    own, ros = _split_ros_args(argv)
    p = argparse.ArgumentParser(prog="play", description="Play a rosbag2 bag (like "
                                "`ros2 bag play`).")
    p.add_argument("bag", help="bag directory")
    p.add_argument("-r", "--rate", type=float, default=1.0, help="speed factor")
    p.add_argument("-l", "--loop", action="store_true")
    p.add_argument("--start-offset-s", type=float, default=0.0, help="skip the first s")
    p.add_argument("--topics", nargs="+", default=[], help="topics to play (default: all)")
    p.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO")
    p.add_argument("--start-paused", action="store_true",
                   help="wait for the player/resume service")
    p.add_argument("--clock", type=float, default=0.0, metavar="HZ",
                   help="publish /clock at this rate")
    p.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                   help="wait until every topic has N subscribers (1 with a `record` "
                        "started first: the recording misses none of the first messages)")
    p.add_argument("--qos-depth", type=int, default=0, metavar="N",
                   help="publisher history depth (0: the recorded publishers'); a larger "
                        "one lets a slow reliable subscriber fall further behind without "
                        "losing messages")
    a = p.parse_args(own)
    params: dict[str, object] = {"bag": a.bag, "rate": float(a.rate), "loop": a.loop,
                                 "start_offset_s": float(a.start_offset_s),
                                 "start_paused": a.start_paused, "clock_hz": float(a.clock),
                                 "wait_for_subscribers": a.wait_for_subscribers,
                                 "qos_depth": a.qos_depth}
    if a.topics:
        params["topics"] = ",".join(a.topics)
    if a.remap:
        params["remap"] = ",".join(a.remap)
    from .core import BagError, BagReader

    try:
        BagReader(a.bag).close()
    except BagError as error:
        print(f"play: {error}", file=sys.stderr)
        return 2
    from .player_node import main

    main(_param_args(params, ros))
    return 0


def info_main(argv: list[str] | None = None) -> int:
    """``info``: print what ``ros2 bag info`` prints."""
    p = argparse.ArgumentParser(prog="info", description="Summarise a rosbag2 bag (like "
                                "`ros2 bag info`).")
    p.add_argument("bag", help="bag directory")
    a = p.parse_args(argv)
    from .core import BagError, format_info

    try:
        print(format_info(a.bag))
    except BagError as error:
        print(f"info: {error}", file=sys.stderr)
        return 2
    return 0


def recover_main(argv: list[str] | None = None) -> int:
    """``recover``: rebuild an interrupted bag from its complete chunks."""
    p = argparse.ArgumentParser(prog="recover", description="Rebuild a bag whose recording "
                                "was killed: keeps every message of every complete chunk.")
    p.add_argument("bag", help="bag directory")
    p.add_argument("--force", action="store_true", help="rewrite even a complete bag")
    a = p.parse_args(argv)
    from .core import BagError, recover

    try:
        r = recover(a.bag, force=a.force)
    except BagError as error:
        print(f"recover: {error}", file=sys.stderr)
        return 2
    topics = ", ".join(f"{t} {n}" for t, n in r.topics.items())
    print(f"recovered {r.messages} messages ({topics}) into {r.path}; reading stopped at: "
          f"{r.stopped_at}; the original file is kept as {r.backup}")
    return 0


def plot_main(argv: list[str] | None = None) -> int:
    """``plot``: draw one episode of a bag."""
    p = argparse.ArgumentParser(prog="plot", description="Draw one tracking episode of a "
                                "bag: 3D paths of particle and scan centre, x/y/z against "
                                "time, counts per lobe, lateral and axial error, loop delay "
                                "and deadline misses. Draws what the bag has and names what "
                                "it lacks.")
    p.add_argument("bag", help="bag directory")
    p.add_argument("-o", "--output", default="run.png", help="PNG file to write")
    p.add_argument("--episode", type=int, default=None,
                   help="episode index (default: the bag's first)")
    a = p.parse_args(argv)
    from .core import BagError
    from .core.plot import plot_run

    try:
        missing = plot_run(a.bag, a.output, a.episode)
    except (BagError, OSError) as error:
        print(f"plot: {error}", file=sys.stderr)
        return 2
    print(f"wrote {a.output}" + (f" ({missing})" if missing else ""))
    return 0


def _exit(fn):  # console scripts exit with the returned code
    def run() -> None:
        raise SystemExit(fn())
    run.__doc__ = fn.__doc__
    return run


record = _exit(record_main)
play = _exit(play_main)
info = _exit(info_main)
recover = _exit(recover_main)
plot = _exit(plot_main)
