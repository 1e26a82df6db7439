"""Checks of command-line input shared by the commands (each raises InputError naming the flag)."""
from __future__ import annotations

import os

from harness.cli.errors import InputError


def variation_args(p) -> None:
    p.add_argument("--fas", action="store_true", help="fixed roles: right acting, left stabilizing")
    p.add_argument("--nsv", action="store_true", help="no size variation")
    p.add_argument("--appearance", default=None)
    p.add_argument("--spawn", default="official", choices=["official", "reduced"],
                   help="spawn boundaries: the official ones, or this project's earlier reduced areas")
    p.add_argument("--colours", default="official", choices=["official", "fixed"],
                   help="Open Jar's jar and Hand Over's cube: one of RLBench's 20 colours per episode (official), "
                        "or the appearance's own")
    from tasks.sim import BACKENDS
    p.add_argument("--sim", default="pybullet", choices=list(BACKENDS), help="the simulator backend")
    p.add_argument("--cameras", default="front,left_wrist,right_wrist", help="comma-separated camera set")
    p.add_argument("--image-size", type=int, default=128)


def comma_list(value: str, known, flag: str, what: str) -> tuple[str, ...]:
    """``value`` split at commas; every item one of ``known``, at least one (else InputError)."""
    items = tuple(v for v in value.split(",") if v)
    bad = [v for v in items if v not in known]
    if bad or not items:
        raise InputError(f"{flag}: unknown {what} {bad[0] if bad else '(none)'!r}; known: {', '.join(known)}")
    return items


def check_common(args) -> tuple[str, ...]:
    from tasks.registry import TASK_NAMES
    from tasks.scene import CAMERA_NAMES
    if args.task not in TASK_NAMES:
        raise InputError(f"--task: unknown task {args.task!r}; known: {', '.join(TASK_NAMES)}")
    cams = comma_list(args.cameras, CAMERA_NAMES, "--cameras", "camera")
    if args.image_size <= 0:
        raise InputError(f"--image-size must be positive, got {args.image_size}")
    if args.appearance is not None:
        from tasks.registry import get_task
        apps = get_task(args.task).appearances
        if args.appearance not in (*apps, "random"):
            raise InputError(f"--appearance: unknown appearance {args.appearance!r} for {args.task}; "
                             f"known: {', '.join(apps)}, random")
        cls = get_task(args.task)
        if cls.appearance_is_colour and getattr(args, "colours", "official") == "official":
            raise InputError(f"--appearance: {args.task}'s appearances are its object's colour, which the "
                             f"official colours draw per episode; add --colours fixed to choose one")
    return cams


def writable_dir(path: str, flag: str) -> None:
    """Creates ``path`` if needed and proves a file can be written there."""
    import tempfile
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".probe_"):
            pass
    except OSError as e:
        raise InputError(f"{flag}: {path!r} is not a writable directory ({e.strerror})") from None
