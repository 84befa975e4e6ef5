"""kpde: kernel-based Eulerian solvers for ∂t ρ + f(t, x, ρ, ∇ρ) = 0 (type stubs)."""

from os import PathLike
from typing import Any, Callable, Mapping, Optional, Sequence, Union

import numpy as np
import numpy.typing as npt

__version__: str

class InputError(ValueError):
    """Bad input; the message names the file, the key, the offending value and what was expected."""

class SolveError(RuntimeError):
    """A failed solve (blow-up, a guard set to stop)."""

    summary: dict[str, Any]

Number = Union[int, float, str]

class Result:
    @property
    def linf_error(self) -> Optional[float]:
        """max over steps and grid points of |ρ − [ρ]| (the paper's error); None without an exact solution."""
    @property
    def steps(self) -> int: ...
    @property
    def summary(self) -> dict[str, Any]:
        """The keys and values of `kpde run --json`."""
    @property
    def grid(self) -> tuple[npt.NDArray[np.float64], ...]:
        """One 1-D coordinate array per axis."""
    @property
    def rho(self) -> npt.NDArray[np.float64]:
        """The coefficients at t_end, in the grid's shape."""
    @property
    def reconstruction(self) -> npt.NDArray[np.float64]:
        """[ρ] at the grid points at t_end."""
    @property
    def exact(self) -> Optional[npt.NDArray[np.float64]]:
        """The exact solution at t_end, when the problem gives one."""
    @property
    def history(self) -> dict[str, npt.NDArray[np.float64]]:
        """{"t": step times, "error": the step's max |ρ − [ρ]| (NaN without an exact solution)}."""

class Problem:
    def solve(
        self,
        h: Optional[Number] = None,
        eps: Optional[Number] = None,
        t_end: Optional[Number] = None,
        dt: Optional[Number] = None,
        cfl: Optional[Number] = None,
        scheme: Optional[str] = None,
        threads: Optional[int] = None,
        engine: Optional[str] = None,
        params: Optional[Mapping[str, Any]] = None,
        initial: Optional[npt.ArrayLike] = None,
        progress: Optional[Callable[[float, int, Optional[float]], Any]] = None,
        out: Union[None, bool, str, PathLike[str]] = None,
        *,
        no_skip: bool = False,
        no_hoist: bool = False,
        no_fold: bool = False,
        max_memory: Optional[float] = None,
        strict: bool = False,
        set: Sequence[str] = (),
    ) -> Result:
        """Solve; keywords replace the file's values as the command line's options do.

        out=None writes no files, out=True where the file's [output] says, out="dir" there.
        progress(t, step, error) is called at the first step, at the step that reaches
        t_end, and at most about ten times a second between. Ctrl-C stops at
        the end of a step and raises KeyboardInterrupt.
        """
    def check(self) -> dict[str, str]:
        """What `kpde check` prints, label → text."""
    def sweep(
        self,
        h: Optional[Sequence[float]] = None,
        eps: Optional[Sequence[float]] = None,
        ratio: Optional[float] = None,
        paper_table: bool = False,
        dt_over_eps: Optional[float] = None,
        jobs: Optional[int] = None,
        set: Optional[Sequence[str]] = None,
    ) -> dict[str, Any]:
        """A convergence study: arrays h, eps, linf_error, wall_seconds; the fit; the markdown table."""

class Kernel:
    def eval(self, r: Union[float, npt.ArrayLike]) -> Any:
        """The radial profile η(r) of ζ(x) = η(|x|)."""
    @property
    def weights(self) -> list[float]: ...
    @property
    def scales(self) -> list[float]: ...
    @property
    def moments(self) -> list[float]: ...
    @property
    def support(self) -> float: ...

def load(path: Union[str, PathLike[str]]) -> Problem:
    """Load a .kpde problem file."""

def loads(text: str, name: str = "<string>") -> Problem:
    """A problem from the text of a .kpde file."""

def from_dict(d: Mapping[str, Any], name: str = "<dict>") -> Problem:
    """A problem from the file's tables as nested dicts (e.g. from tomllib)."""

def kernel(dim: int, k: int, order: int, scales: Optional[Sequence[float]] = None) -> Kernel:
    """The Wendland kernel combination kpde uses."""
