"""The tasks the simulator runs: the six Distracting Control Suite tasks (the paper's action
repeat and DCS's per-domain constants: floor alpha, whether the camera stays above the floor),
any other task of dm_control's suite (``domain_task``), or a plug-in: an entry point
``package.module:factory`` or ``path/file.py:factory`` whose factory returns a dm_control
``control.Environment``, alone or with the simulator's settings for it (a mapping of
``TaskSettings``' fields). ``load_task`` turns a name into the environment and its settings,
or a ``TaskError`` that names what is wrong."""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from vibr_interface import DCS_ACTION_REPEATS


@dataclass(frozen=True)
class TaskSettings:
    """What the simulator needs of a task beside its dm_control environment."""

    action_repeat: int = 4          # physics control steps per agent step (the paper's "4 otherwise")
    floor_alpha: float = 0.3        # DCS's alpha of the floor planes (material "grid") over the background
    camera_upper_half: bool = True  # a walking camera stays above the floor and looks without roll
    camera_body: int | str = 1      # body (index or name) whose subtree's centre of mass moving cameras centre on

    def check(self, where: str) -> TaskSettings:
        """This, or a TaskError naming the bad field."""
        if isinstance(self.action_repeat, bool) or not isinstance(self.action_repeat, (int, np.integer)) \
                or self.action_repeat < 1:
            raise TaskError(f"{where}: action_repeat must be an integer >= 1, got {self.action_repeat!r}")
        if isinstance(self.floor_alpha, bool) or not isinstance(self.floor_alpha, (int, float)) \
                or not 0.0 <= self.floor_alpha <= 1.0:
            raise TaskError(f"{where}: floor_alpha must be a number within [0, 1], got {self.floor_alpha!r}")
        if not isinstance(self.camera_upper_half, bool):
            raise TaskError(f"{where}: camera_upper_half must be true or false, got {self.camera_upper_half!r}")
        if isinstance(self.camera_body, bool) or not isinstance(self.camera_body, (int, np.integer, str)):
            raise TaskError(f"{where}: camera_body must be a body index or name, got {self.camera_body!r}")
        return self

    @classmethod
    def of(cls, values: Mapping[str, Any], where: str) -> TaskSettings:
        """Settings from a mapping of field names; TaskError for an unknown name or a bad value."""
        known = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(str(k) for k in values if k not in known)
        if unknown:
            raise TaskError(f"{where}: unknown settings {', '.join(unknown)}; valid settings: {', '.join(known)}")
        return cls(**values).check(where)


@dataclass(frozen=True)
class TaskSpec:
    """One DCS task as the simulator runs it."""

    name: str                 # e.g. "cartpole_swingup"
    domain: str               # dm_control domain, e.g. "cartpole"
    task: str                 # dm_control task, e.g. "swingup"
    action_repeat: int        # physics control steps per agent step (paper, appendix F)
    floor_alpha: float        # DCS ground-plane alpha over the background video
    camera_upper_half: bool   # DCS keeps the moving camera above the floor (all but reacher)

    @property
    def settings(self) -> TaskSettings:
        return TaskSettings(self.action_repeat, self.floor_alpha, self.camera_upper_half)


TASKS: dict[str, TaskSpec] = {
    name: TaskSpec(name, domain, task, DCS_ACTION_REPEATS[name], floor_alpha, upper_half)
    for name, domain, task, floor_alpha, upper_half in (
        ("cartpole_swingup", "cartpole", "swingup", 0.3, True),
        ("walker_walk", "walker", "walk", 1.0, True),
        ("cheetah_run", "cheetah", "run", 1.0, True),
        ("finger_spin", "finger", "spin", 0.3, True),
        ("reacher_easy", "reacher", "easy", 0.0, False),
        ("ball_in_cup_catch", "ball_in_cup", "catch", 0.3, True),
    )
}
# The other tasks of a DCS domain take its constants (DCS keeps them per domain).
DOMAIN_SETTINGS: dict[str, TaskSettings] = {spec.domain: spec.settings for spec in TASKS.values()}

ENTRY_POINT_FORMS = "package.module:factory or path/file.py:factory"


class TaskError(ValueError):
    """A task that cannot be run; the message names the task and what is wrong with it."""


def get_task(name: str) -> TaskSpec:
    """The DCS task called ``name``; an unknown name raises ValueError listing the valid ones."""
    try:
        return TASKS[name]
    except KeyError:
        raise TaskError(f"unknown DCS task {name!r}; valid tasks: {', '.join(TASKS)}") from None


def suite_task(name: str) -> tuple[str, str] | None:
    """(domain, task) of a dm_control suite task written ``domain_task``, else None."""
    if name in TASKS:
        return TASKS[name].domain, TASKS[name].task
    from dm_control import suite

    for domain, task in suite.ALL_TASKS:
        if name == f"{domain}_{task}":
            return domain, task
    return None


def is_entry_point(name: str) -> bool:
    """Whether ``name`` is written as a plug-in entry point (``target:factory``)."""
    return ":" in name


@dataclass
class LoadedTask:
    """A task ready to run: its dm_control environment and the simulator's settings for it."""

    name: str
    environment: Any  # dm_control.rl.control.Environment
    settings: TaskSettings


def load_task(name: str) -> LoadedTask:
    """The environment and settings of the task ``name`` (see the module's docstring), checked:
    a TaskError names what is wrong (an unknown name, an entry point that does not import, a
    factory that raises or returns something else, a model without cameras, ...)."""
    from dm_control import suite

    if is_entry_point(name):
        environment, settings = _from_factory(name, entry_point(name))
    else:
        found = suite_task(name)
        if found is None:
            raise TaskError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}, any dm_control suite task "
                            f"as domain_task (e.g. cartpole_balance, walker_run), or a plug-in entry point "
                            f"{ENTRY_POINT_FORMS}")
        domain, task = found
        # The world reseeds task.random at every reset; the generator's start does not matter.
        environment = suite.load(domain, task, task_kwargs={"random": np.random.RandomState(0)})
        settings = TASKS[name].settings if name in TASKS else DOMAIN_SETTINGS.get(domain, TaskSettings())
    check_environment(name, environment, settings)
    return LoadedTask(name, environment, settings)


def entry_point(name: str) -> Callable[[], Any]:
    """The factory an entry point names; a TaskError when it cannot be found."""
    target, _, attribute = name.rpartition(":")
    if not target or not attribute.isidentifier():
        raise TaskError(f"task {name!r}: a plug-in entry point is {ENTRY_POINT_FORMS}")
    if target.endswith(".py"):
        module = _import_file(name, Path(target).expanduser())
    else:
        module = _import_module(name, target)
    factory = getattr(module, attribute, None)
    if factory is None:
        found = sorted(n for n, v in vars(module).items() if callable(v) and not n.startswith("_"))
        raise TaskError(f"task {name!r}: {target} has no {attribute!r}"
                        + (f" (it has {', '.join(found)})" if found else ""))
    if not callable(factory):
        raise TaskError(f"task {name!r}: {target}:{attribute} is a {type(factory).__name__}, not a function")
    return factory


def _import_module(name: str, module: str) -> Any:
    """``module`` imported with the current directory on the path (as ``python -m`` has it), so
    a package beside the user's shell needs no installing."""
    cwd = os.getcwd()
    added = cwd not in sys.path
    if added:
        sys.path.insert(0, cwd)
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as err:
        if err.name and module.startswith(err.name):
            raise TaskError(f"task {name!r}: no module {err.name!r} (importable from the Python path or from "
                            f"{cwd}); a plug-in entry point is {ENTRY_POINT_FORMS}") from err
        raise TaskError(f"task {name!r}: importing {module} failed: {type(err).__name__}: {err}") from err
    except Exception as err:
        raise TaskError(f"task {name!r}: importing {module} failed: {type(err).__name__}: {err}") from err
    finally:
        if added and cwd in sys.path:
            sys.path.remove(cwd)


def _import_file(name: str, path: Path) -> Any:
    if not path.is_file():
        raise TaskError(f"task {name!r}: no such file {path} (relative to {os.getcwd()})")
    module_name = f"vibr_task_{path.stem}_{abs(hash(str(path.resolve()))):x}"
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module  # dataclasses and pickling look modules up here
    try:
        spec.loader.exec_module(module)
    except Exception as err:
        del sys.modules[module_name]
        raise TaskError(f"task {name!r}: running {path} failed: {type(err).__name__}: {err}") from err
    return module


def _from_factory(name: str, factory: Callable[[], Any]) -> tuple[Any, TaskSettings]:
    """What the factory returns: an Environment, or (Environment, settings), settings a mapping
    of TaskSettings' fields (or a TaskSettings)."""
    from dm_control.rl import control

    try:
        made = factory()
    except Exception as err:
        raise TaskError(f"task {name!r}: its factory raised {type(err).__name__}: {err}") from err
    environment, settings = (made if isinstance(made, tuple) and len(made) == 2 else (made, {}))
    expected = ("a dm_control.rl.control.Environment, or a pair (Environment, settings) with settings a "
                f"mapping of {', '.join(f.name for f in dataclasses.fields(TaskSettings))}")
    if not isinstance(environment, control.Environment):
        raise TaskError(f"task {name!r}: its factory returned {_describe(made)}; expected {expected}")
    where = f"task {name!r}: the settings its factory returned"
    if isinstance(settings, TaskSettings):
        return environment, settings.check(where)
    if not isinstance(settings, Mapping):
        raise TaskError(f"{where} are {_describe(settings)}; expected {expected}")
    return environment, TaskSettings.of(settings, where)


def _describe(value: Any) -> str:
    if isinstance(value, tuple):
        return f"a tuple of {len(value)} ({', '.join(type(v).__name__ for v in value)})"
    return "None" if value is None else f"a {type(value).__name__}"


def check_environment(name: str, environment: Any, settings: TaskSettings) -> None:
    """TaskError unless the world can run ``environment``: a model with cameras, a task with
    the ``random`` generator that episodes are seeded through, bounded actions, a known camera body."""
    model = environment.physics.model.ptr
    if model.ncam == 0:
        raise TaskError(f"task {name!r}: its model has no cameras; the observers render the model's cameras, "
                        "so add at least one <camera> to the MJCF")
    if not isinstance(getattr(environment.task, "random", None), np.random.RandomState):
        raise TaskError(f"task {name!r}: its task has no numpy RandomState in task.random, through which every "
                        "episode is seeded (derive the task from dm_control.suite.base.Task)")
    spec = environment.action_spec()
    low, high = getattr(spec, "minimum", None), getattr(spec, "maximum", None)
    if low is None or high is None or len(spec.shape) != 1 or not (
            np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise TaskError(f"task {name!r}: its action spec must be a bounded vector (dm_env BoundedArray with "
                        f"finite bounds), got {spec}")
    body = settings.camera_body
    names = [model.body(i).name for i in range(model.nbody)]
    if (body not in names) if isinstance(body, str) else not 0 <= body < model.nbody:
        choices = ", ".join(f"{i} ({n or 'world'})" for i, n in enumerate(names))
        raise TaskError(f"task {name!r}: unknown camera_body {body!r}; valid bodies: {choices}")


def camera_body_id(model: Any, settings: TaskSettings) -> int:
    """The index of the body moving cameras centre on (``load_task`` checked it)."""
    import mujoco

    body = settings.camera_body
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body) if isinstance(body, str) else int(body)


def task_settings(name: str) -> TaskSettings:
    """The settings of a task, without building a DCS or suite task (a plug-in's factory runs)."""
    if not is_entry_point(name):
        found = suite_task(name)
        if found is not None:
            return TASKS[name].settings if name in TASKS else DOMAIN_SETTINGS.get(found[0], TaskSettings())
    return load_task(name).settings
