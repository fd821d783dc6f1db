"""The systemd unit `deploy install` writes: the runtime as a notify service.

Type=notify with WatchdogSec: systemd counts the service started at READY and
kills and restarts it when the loop's WATCHDOG pings stop (onboard.runtime.service);
Restart=on-failure restarts it after a crash or a failed start too, without
end (StartLimitIntervalSec=0: a robot whose controller boots late keeps
trying). SIGTERM stops it cleanly: the loop finishes its cycle, says STOPPING,
closes the recording. Scheduling comes from the robot config's [runtime]:
cpu_affinity (CPUAffinity=), nice (Nice=), realtime_priority (SCHED_FIFO: set
by systemd, so the service needs no privilege of its own). BLAS threads are
pinned to 1 in its environment.
"""

from pathlib import Path

from onboard.errors import DeployError

UNIT_NAME = "legged-mcl.service"
STOP_SECONDS = 15  # SIGTERM to SIGKILL: room for the recording's last sync


def systemd_unit(prefix, robot, description, map_yaml=None, user=None) -> str:
    """The unit's text for an installation under `prefix`, running robot config
    `prefix`/current/robot/robot.toml (a RobotConfig `robot`)."""
    prefix = Path(prefix).absolute()
    current = prefix / "current"
    rt = robot.runtime
    command = [str(current / "venv" / "bin" / "python"), "-m", "onboard", "--config",
               str(current / "robot" / "robot.toml"), "--quiet"]
    if map_yaml:
        command += ["--map", str(current / map_yaml)]
    service = [
        "Type=notify",
        "NotifyAccess=main",
        f"ExecStart={' '.join(unit_word(c) for c in command)}",
        f"WorkingDirectory={unit_word(str(prefix))}",
        "Environment=OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONUNBUFFERED=1",
        "Restart=on-failure",
        "RestartSec=2",
        f"WatchdogSec={rt.watchdog:g}",
        "TimeoutStartSec=60",
        f"TimeoutStopSec={STOP_SECONDS}",
        "KillSignal=SIGTERM",
    ]
    if user:
        service.append(f"User={user}")
    if rt.cpu_affinity:
        service.append("CPUAffinity=" + " ".join(str(c) for c in rt.cpu_affinity))
    if rt.nice:
        service.append(f"Nice={rt.nice}")
    if rt.realtime_priority:
        service += ["CPUSchedulingPolicy=fifo", f"CPUSchedulingPriority={rt.realtime_priority}"]
    lines = ["# Written by `legged-mcl deploy install`; a new install rewrites it.", "[Unit]",
             f"Description={' '.join(description.split())}", "After=network.target", "StartLimitIntervalSec=0", "",
             "[Service]", *service, "", "[Install]", "WantedBy=multi-user.target"]
    return "\n".join(lines) + "\n"


def unit_word(word):
    """A word of a unit line: plain characters only (systemd would expand `%` and `$`,
    split at spaces, unescape backslashes), so nothing needs quoting."""
    if not word or not all(c.isalnum() or c in "/._-+:=@," for c in word):
        raise DeployError(f"{word!r}: a unit's paths may use letters, digits and / . _ - + : = @ , only")
    return word
