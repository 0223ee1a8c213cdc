"""``ctr.sweep``: many independent solves or simulations through any executor."""

from __future__ import annotations

import itertools
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from typing import (
    Any,
    Callable,
    Dict,
    Iterable,
    List,
    Mapping,
    Optional,
    Protocol,
    Sequence,
    TypeVar,
    Union,
    runtime_checkable,
)

T = TypeVar("T")

# a mapping of names to value lists, or an iterable of keyword-argument mappings
ParameterGrid = Union[Mapping[str, Any], Iterable[Mapping[str, Any]]]


@runtime_checkable
class HasExecutor(Protocol):
    """Anything that hands out a ``concurrent.futures.Executor``, such as a
    ``dask.distributed.Client`` (``client.get_executor()``)."""

    def get_executor(self, **kwargs: Any) -> Executor: ...


def expand_grid(parameter_grid: ParameterGrid) -> List[Dict[str, Any]]:
    """The list of keyword-argument dicts a grid stands for.

    A mapping of names to value lists is the Cartesian product of the lists (the last name
    varies fastest); an iterable of mappings is taken as given.
    """
    if isinstance(parameter_grid, Mapping):
        names = list(parameter_grid)
        for name in names:
            if not isinstance(name, str):
                raise TypeError(f"`parameter_grid`: parameter names must be str, got {name!r}")
        axes = []
        for name in names:
            values = parameter_grid[name]
            if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
                raise TypeError(
                    f"`parameter_grid[{name!r}]`: expected an iterable of values, got "
                    f"{type(values).__name__}"
                )
            axes.append(list(values))
        return [dict(zip(names, combo)) for combo in itertools.product(*axes)]
    if isinstance(parameter_grid, (str, bytes)) or not isinstance(parameter_grid, Iterable):
        raise TypeError(
            "`parameter_grid`: expected a mapping of names to value lists or an iterable of "
            f"mappings, got {type(parameter_grid).__name__}"
        )
    points = []
    for i, p in enumerate(parameter_grid):
        if not isinstance(p, Mapping):
            raise TypeError(
                f"`parameter_grid[{i}]`: expected a mapping of keyword arguments, got "
                f"{type(p).__name__}"
            )
        points.append(dict(p))
    return points


def _run_chunk(function: Callable[..., T], chunk: Sequence[Mapping[str, Any]]) -> List[T]:
    """Runs one chunk of grid points in a worker."""
    return [function(**p) for p in chunk]


def sweep(
    function: Callable[..., T],
    parameter_grid: ParameterGrid,
    executor: Union[Executor, HasExecutor, None] = None,
    *,
    chunksize: int = 1,
    max_workers: Optional[int] = None,
) -> List[T]:
    """Calls ``function(**point)`` for every point of ``parameter_grid`` and returns the
    results in grid order.

    ``parameter_grid``: a mapping of parameter names to value lists (their Cartesian product)
    or an iterable of keyword-argument mappings.

    ``executor``: any ``concurrent.futures.Executor`` (a thread pool, a process pool, Ray's or
    Dask's executor) or a ``dask.distributed.Client``; by default a local process pool with
    ``max_workers`` processes, shut down before returning. ``function`` and its arguments must
    be picklable for process pools and clusters (a module-level function; ``ctr.Robot`` and
    ``ctr.Solution`` pickle). ``chunksize`` grid points go to a worker as one task, which
    amortises the per-task overhead of short calls.

    The first exception raised by a call (in grid order) is raised again here, after the
    remaining tasks were cancelled or finished.
    """
    if not callable(function):
        raise TypeError(f"`function`: expected a callable, got {type(function).__name__}")
    if isinstance(chunksize, bool) or not isinstance(chunksize, int) or chunksize < 1:
        raise ValueError(f"`chunksize`: expected an int >= 1, got {chunksize!r}")
    points = expand_grid(parameter_grid)
    chunks = [points[i : i + chunksize] for i in range(0, len(points), chunksize)]
    if not chunks:
        return []
    own = executor is None
    if executor is None:
        pool: Executor = ProcessPoolExecutor(max_workers=max_workers)
    elif isinstance(executor, Executor):
        pool = executor
    elif isinstance(executor, HasExecutor):
        pool = executor.get_executor()
    else:
        raise TypeError(
            "`executor`: expected a concurrent.futures.Executor or a dask.distributed.Client, "
            f"got {type(executor).__name__}"
        )
    try:
        futures: List[Future[List[T]]] = [pool.submit(_run_chunk, function, c) for c in chunks]
        results: List[T] = []
        try:
            for f in futures:
                results.extend(f.result())
        except BaseException:
            for f in futures:
                f.cancel()
            raise
        return results
    finally:
        if own:
            pool.shutdown(wait=True)


__all__ = ["sweep", "expand_grid", "HasExecutor", "ParameterGrid"]
