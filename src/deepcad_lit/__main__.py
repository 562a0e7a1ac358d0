"""``python -m deepcad_lit [task=NAME] [overrides...]``: one Hydra entry for every job.

The task group (``conf/task/NAME.yaml``) names the function that runs the job
(``entry: deepcad_lit.tasks.MODULE.run``); each takes the composed config.

What this entry adds around the job:

- The console. Hydra's root handlers print every log line (and write the run's
  ``__main__.log``); Lightning's package adds a console handler of its own on import, so
  each of its lines came twice. Once ``lightning`` is imported (now or later, see
  :class:`_AfterImport`), its handlers are removed and its records go to Hydra's handlers
  alone. Lightning's product tips ("💡 Tip: ...": records on its ``rank_zero`` loggers, with
  no setting to turn them off) are dropped by a logging filter, and two warnings a user
  cannot act on are ignored by exact message (:data:`QUIET_WARNINGS`).
- The allocator: :func:`deepcad_lit.machine.keep_freed_memory` (large CPU tensors reuse
  their pages instead of faulting them in every step; ``DEEPCAD_MALLOC=default`` leaves it).
- torchrun: its processes agree on one run folder (:func:`torchrun_processes_agree`).
- Failed jobs: a job that raises leaves ``failed.json`` in its run folder (the error and
  its message; :mod:`deepcad_lit.run_status`), so ``task=collect`` shows a
  failed run of a multirun as failed; a new attempt in the same folder removes it first.
- Errors. A mistake in the command (an unknown option or key, a missing value, a path with
  no data, a checkpoint that does not fit, no GPU for ``trainer=gpu``) prints
  ``error: ...`` and ``fix: ...`` on stderr and exits with status 2, with no stack trace.
  ``HYDRA_FULL_ERROR=1`` shows the full trace instead, as Hydra does; anything else (a bug)
  raises as usual.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import logging
import os
import re
import sys
import warnings
from collections.abc import Callable

import hydra
from hydra.utils import get_method
from omegaconf import DictConfig

from deepcad_lit.machine import keep_freed_memory
from deepcad_lit.run_status import clear_failure, write_failure

USAGE_EXIT = 2

# (category, message regex) of warnings that say nothing a user can act on.
QUIET_WARNINGS = (
    # torch 2.13 deprecates a class that Lightning's own _pytree helper still uses
    (FutureWarning, r"`isinstance\(treespec, LeafSpec\)` is deprecated"),
    # an epoch shorter than log_every_n_steps: the epoch-level values are logged anyway
    (UserWarning, r"The number of training batches \(\d+\) is smaller than the logging "
                  r"interval"),
    # the frozen autoencoder inside the point-cloud encoder's module is in eval mode on purpose
    (UserWarning, r"Found \d+ module\(s\) in eval mode at the start of training"),
)
TIP_PREFIX = "💡 Tip:"       # how Lightning starts its advertisements
TIP_LOGGERS = ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero")

_task_name: str | None = None         # the running job's task_name, for error messages


# --- the console ---------------------------------------------------------------------------

class DropTips(logging.Filter):
    """Drops Lightning's product tips (records whose message starts with "💡 Tip:")."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(TIP_PREFIX)


class _AfterImport(importlib.abc.MetaPathFinder):
    """Calls ``callback()`` right after the top-level package ``name`` is first imported.

    A finder at the front of ``sys.meta_path`` that, asked for ``name``, steps aside, lets
    the other finders find it, and wraps the loader's ``exec_module``. Jobs import Lightning
    lazily (or not at all, e.g. ``task=convert``), so importing it here would cost every job
    seconds."""

    def __init__(self, name: str, callback: Callable[[], None]):
        self.name, self.callback = name, callback

    def find_spec(self, fullname, path=None, target=None):
        if fullname != self.name:
            return None
        if self in sys.meta_path:
            sys.meta_path.remove(self)
        spec = importlib.util.find_spec(fullname)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        exec_module = spec.loader.exec_module

        def exec_then_call(module) -> None:
            exec_module(module)
            self.callback()

        spec.loader.exec_module = exec_then_call
        return spec


def after_import(name: str, callback: Callable[[], None]) -> None:
    """``callback()`` now if ``name`` is imported already, else as soon as it is."""
    if name in sys.modules:
        callback()
    elif not any(isinstance(f, _AfterImport) and f.name == name for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterImport(name, callback))


def _lightning_logs_to_hydra() -> None:
    """Lightning's records go to the root's (Hydra's) handlers only: the handler that
    ``lightning/__init__.py`` adds to its logger is removed (it printed each line again)."""
    root_handlers = logging.getLogger().handlers
    if not root_handlers:               # no Hydra logging (a test harness): leave it be
        return
    for name in ("lightning", "lightning.pytorch", "lightning.fabric"):
        logger = logging.getLogger(name)
        for handler in list(logger.handlers):
            if handler not in root_handlers:
                logger.removeHandler(handler)
        logger.propagate = True


def quiet_console() -> None:
    """Each line once, no advertisements, no warnings a user cannot act on (module doc)."""
    for category, message in QUIET_WARNINGS:
        warnings.filterwarnings("ignore", message=message, category=category)
    tips = DropTips()
    for name in TIP_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, DropTips) for f in logger.filters):
            logger.addFilter(tips)
    for handler in logging.getLogger().handlers:       # whatever logger a tip comes from
        if not any(isinstance(f, DropTips) for f in handler.filters):
            handler.addFilter(tips)
    after_import("lightning", _lightning_logs_to_hydra)


# --- checks every job shares -----------------------------------------------------------

def check_devices(cfg: DictConfig) -> None:
    """``trainer=gpu`` (or ``device=cuda``) on a machine whose torch sees no GPU: a
    UsageError now, rather than Lightning's "No supported gpu backend found!" later."""
    from deepcad_lit.cad.errors import UsageError

    trainer = cfg.get("trainer") or {}
    accelerator = str(trainer.get("accelerator", "cpu")) if "_target_" in trainer else "cpu"
    device = str(cfg.get("device") or "cpu")
    wants_gpu = accelerator in ("gpu", "cuda") or device.startswith("cuda")
    if not wants_gpu:
        return
    import torch
    if torch.cuda.is_available():
        return
    build = "a CPU-only build" if torch.version.cuda is None else f"CUDA {torch.version.cuda}"
    if accelerator in ("gpu", "cuda"):
        raise UsageError(f"trainer.accelerator={accelerator} (trainer=gpu/ddp) but torch "
                         f"({build}) sees no GPU on this machine",
                         "run on the CPU with trainer=cpu (the default), or install a CUDA "
                         "build of torch on a machine with an NVIDIA GPU")
    raise UsageError(f"device={device} but torch ({build}) sees no GPU on this machine",
                     "device=cpu")


@hydra.main(version_base="1.3", config_path="../../conf", config_name="config")
def main(cfg: DictConfig):
    global _task_name
    _task_name = cfg.get("task_name")
    keep_freed_memory()             # large tensors reuse their pages (machine.py says why)
    quiet_console()
    run_dir = _output_dir(cfg)
    if run_dir is not None:            # this attempt's verdict replaces an earlier one's
        clear_failure(run_dir)
    try:
        check_devices(cfg)
        return get_method(cfg.entry)(cfg)
    except (Exception, KeyboardInterrupt) as exc:
        if run_dir is not None:        # task=collect shows the run as failed, with why
            try:
                write_failure(run_dir, exc, _task_name, cfg.get("method"))
            except OSError as e:
                logging.getLogger(__name__).warning("could not record the failure in %s: %s",
                                                    run_dir, e)
        raise


def _output_dir(cfg: DictConfig):
    """The job's run folder (``paths.output_dir``), or None where there is none to resolve."""
    from pathlib import Path
    try:
        folder = cfg.paths.output_dir
    except Exception:                 # no paths group, or no Hydra runtime to resolve it
        return None
    return Path(str(folder)) if folder else None


# --- errors ------------------------------------------------------------------------------

def _first_line(text: str) -> str:
    return next((line.strip() for line in str(text).splitlines() if line.strip()), "")


def user_error(exc: BaseException) -> tuple[str, str | None] | None:
    """(message, fix) where ``exc`` is a mistake in the command or its input; None for
    anything else (a bug: it keeps its stack trace)."""
    from hydra.errors import (ConfigCompositionException, InstantiationException,
                              MissingConfigException, OverrideParseException)
    from omegaconf.errors import MissingMandatoryValue

    from deepcad_lit.cad.errors import CADError, UsageError

    if isinstance(exc, UsageError):
        return exc.message, exc.fix
    if isinstance(exc, MissingConfigException):
        missing = exc.missing_cfg_file or ""
        group, _, name = missing.rpartition("/")
        if group and exc.options:
            plus = "+" if group == "experiment" else ""
            return (f"there is no {group} '{name}' (no conf/{missing}.yaml)",
                    f"{plus}{group}=NAME with NAME one of: {', '.join(exc.options)}")
        return _first_line(str(exc)), "check the spelling of the config name"
    if isinstance(exc, OverrideParseException):
        return (f"cannot read the override '{exc.override}': {_first_line(exc.message)}",
                "write overrides as key=value; quote values with spaces, brackets or "
                "commas, e.g. 'key=[a,b]'")
    if isinstance(exc, ConfigCompositionException):
        text = str(exc)
        key = re.search(r"Could not override '([^']+)'", text)
        add = re.search(r"use (\+\S+)", text)
        if key:
            where, _, leaf = key.group(1).rpartition(".")
            return (f"unknown setting '{key.group(1)}': "
                    f"{where or 'the root config'} has no key '{leaf}'",
                    "check its spelling (python -m deepcad_lit ... --cfg job prints every "
                    f"setting){f', or add it as a new key with {add.group(1)}' if add else ''}")
        return _first_line(text), "python -m deepcad_lit ... --cfg job prints the settings"
    if isinstance(exc, MissingMandatoryValue):
        key = getattr(exc, "full_key", None) or _first_line(str(exc)).split(":")[-1].strip()
        task = f"task={_task_name}" if _task_name else "this job"
        return (f"{task} needs a value for '{key}' (it is ??? in its config)",
                f"add {key}=... to the command")
    if isinstance(exc, InstantiationException):
        cause = exc.__cause__
        if cause is not None:
            found = user_error(cause)
            if found is not None:
                return found
            if type(cause).__name__ == "MisconfigurationException":    # Lightning's
                return (f"{_first_line(str(exc))} {_first_line(str(cause))}",
                        "check the trainer settings (python -m deepcad_lit ... --cfg job)")
        return None
    if isinstance(exc, CADError):
        return str(exc), ("check or replace the file named above, or leave it out (a folder "
                          "as input: batch jobs skip such files and list them with the reason)")
    if isinstance(exc, FileNotFoundError):
        return str(exc), ("check the path (a relative path is taken from the folder the "
                          "command runs in)")
    if isinstance(exc, ValueError):
        return str(exc), "check the value named above (HYDRA_FULL_ERROR=1 shows where)"
    return None


class _DropLines:
    """``stream`` without the lines that start with ``prefix`` (everything else delegated)."""

    def __init__(self, stream, prefix: str):
        self._stream, self._prefix = stream, prefix

    def write(self, text: str) -> int:
        if text.startswith(self._prefix):
            return len(text)
        return self._stream.write(text)

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


# --- torchrun ------------------------------------------------------------------------------

RUN_STAMP_ENV = "DEEPCAD_RUN_STAMP"   # the run folder's time stamp (conf/hydra/default.yaml)
RUN_STAMP_KEY = "deepcad_lit/run_stamp"


def torchrun_processes_agree(argv: list[str], environ=os.environ) -> list[str]:
    """Make the processes that torchrun started one run; returns the overrides to add.

    Each process composes its own config, and the run folder is named after the time
    (``hydra.run.dir``: ``.../runs/DATE``): processes that start a second apart would write
    two run folders. So the first process to ask sets the time stamp in torchrun's own store
    (the TCPStore at ``MASTER_ADDR:MASTER_PORT`` that the process group meets at), and every
    process names its folder after it (:data:`RUN_STAMP_ENV`). Processes of global rank > 0
    write no ``.hydra/`` config (rank 0 writes it) and log to ``rank<N>.log`` beside
    ``__main__.log``. Nothing to do outside torchrun, for a multirun, or with
    ``hydra.run.dir`` given."""
    from deepcad_lit.cad.errors import UsageError

    if "TORCHELASTIC_RUN_ID" not in environ or int(environ.get("WORLD_SIZE") or 1) <= 1:
        return []
    if any(a in ("-m", "--multirun") for a in argv):
        return []
    rank = int(environ.get("RANK") or 0)
    extra = [] if rank == 0 else ["hydra.output_subdir=null", f"hydra.job.name=rank{rank}"]
    if any(a.startswith(("hydra.run.dir=", "++hydra.run.dir=")) for a in argv) \
            or RUN_STAMP_ENV in environ:
        return extra
    if environ.get("TORCHELASTIC_USE_AGENT_STORE") != "True":
        raise UsageError("torchrun's processes share no store here (TORCHELASTIC_USE_AGENT_"
                         "STORE is not True), so they cannot agree on one run folder",
                         "name it: hydra.run.dir=DIR (the same for every process)")
    import datetime

    from torch.distributed import TCPStore

    store = TCPStore(environ["MASTER_ADDR"], int(environ["MASTER_PORT"]), is_master=False,
                     timeout=datetime.timedelta(seconds=300))
    mine = datetime.datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    environ[RUN_STAMP_ENV] = store.compare_set(RUN_STAMP_KEY, "", mine).decode()
    return extra


# Hydra writes this before a failed single run's exception; the error line says it better.
HYDRA_JOB_FAILED = "Error executing job with overrides:"


def cli(argv: list[str] | None = None) -> None:
    """Run :func:`main`; report a user's mistake in two lines and exit 2 (module doc)."""
    debug = os.environ.get("HYDRA_FULL_ERROR") == "1"
    # Hydra prints its own (multi-line) report unless HYDRA_FULL_ERROR is set; set, it
    # raises, and the error is reported here
    os.environ["HYDRA_FULL_ERROR"] = "1"
    if argv is not None:
        sys.argv = [sys.argv[0], *argv]
    multirun = any(a in ("-m", "--multirun") for a in sys.argv[1:])
    stderr = sys.stderr
    if not debug and not multirun:
        sys.stderr = _DropLines(stderr, HYDRA_JOB_FAILED)
    try:
        sys.argv += torchrun_processes_agree(sys.argv[1:])
        main()
    except Exception as exc:
        found = None if debug else user_error(exc)
        if found is None:
            raise
        message, fix = found
        sys.stderr = stderr
        sys.stdout.flush()
        print(f"error: {message}", file=sys.stderr)
        if fix:
            print(f"fix: {fix}", file=sys.stderr)
        sys.stderr.flush()
        raise SystemExit(USAGE_EXIT) from None
    finally:
        sys.stderr = stderr


if __name__ == "__main__":
    cli()
