"""gdb script (``gdb -q -nx -x fastdds_deadlock_gdb.py``) that forces, in a node process,
the interleaving in which Fast DDS 2.14 hangs for good while it destroys the participant
(dh_tracker_common/teardown.py): the main thread enters
``DomainParticipant::set_listener(nullptr)`` while a discovery callback is running.

Environment: VICTIM_PID (the node process), MARKS (a folder). The script and its caller
talk through files in MARKS: the script writes a file when a step is done, the caller
creates ``remove_reader`` (its peer then destroys a subscription, which gives the victim's
receive thread a callback) and ``end``.

Steps, in gdb's non-stop mode (a thread at a breakpoint stops alone):
1. ``main_stopped``: the main thread reached ``rmw_fastrtps_shared_cpp::destroy_participant``
   (the bound is armed by then);
2. ``cb_stopped``: a receive thread is inside rmw's discovery callback (Fast DDS counts it
   as running); the main thread is let go into ``set_listener``, which spins;
3. ``released``: the callback is let go 0.3 s later; it then waits for the mutex that the
   spinning thread never releases;
4. the bound's two threads stop where they call ``puts`` and ``_exit`` until the caller
   has seen the deadlock and created ``end``; they are then let go in that order.
"""

import os
import threading
import time

import gdb  # the module exists only inside gdb

PID = int(os.environ["VICTIM_PID"])
MARKS = os.environ["MARKS"]

for command in ("set non-stop on", "set pagination off", "set confirm off",
                "set print thread-events off", "handle all nostop noprint pass",
                "handle SIGINT nostop noprint pass"):
    gdb.execute(command)
gdb.execute(f"attach {PID}")

stopped: dict[str, int] = {}


def mark(name: str) -> None:
    with open(os.path.join(MARKS, name), "w") as f:
        f.write(repr(time.time()))


def marked(name: str, timeout_s: float) -> bool:
    end = time.time() + timeout_s
    while time.time() < end:
        if os.path.exists(os.path.join(MARKS, name)):
            return True
        time.sleep(0.01)
    return False


class StopOnce(gdb.Breakpoint):
    """Stops the thread that hits it (and only that one), once."""

    def __init__(self, spec: str, key: str, enabled: bool = True) -> None:
        super().__init__(spec)
        self.key = key
        self.enabled = enabled

    def stop(self) -> bool:
        stopped[self.key] = gdb.selected_thread().num
        self.enabled = False
        mark(self.key)
        return True


def resume(key: str) -> None:
    gdb.execute(f"thread {stopped[key]}")
    gdb.execute("continue &")


main_bp = StopOnce("rmw_fastrtps_shared_cpp::destroy_participant", "main_stopped")
later = [StopOnce("ParticipantListener::on_subscriber_discovery", "cb_stopped", False),
         StopOnce("puts", "bound_line", False), StopOnce("_exit", "bound_exit", False)]


def drive() -> None:
    time.sleep(1.0)                      # every stop of the attach has been reported
    gdb.post_event(lambda: gdb.execute("continue -a &"))
    time.sleep(0.5)
    mark("attached")
    if not marked("main_stopped", 60):
        return

    def enable() -> None:
        for bp in later:
            bp.enabled = True
    gdb.post_event(enable)
    time.sleep(0.05)
    mark("remove_reader")
    if not marked("cb_stopped", 20):
        return
    gdb.post_event(lambda: resume("main_stopped"))
    time.sleep(0.3)
    gdb.post_event(lambda: resume("cb_stopped"))
    mark("released")
    if not (marked("end", 60) and marked("bound_line", 30) and marked("bound_exit", 30)):
        return
    gdb.post_event(lambda: resume("bound_line"))
    time.sleep(0.2)
    gdb.post_event(lambda: resume("bound_exit"))


threading.Thread(target=drive, daemon=True).start()
