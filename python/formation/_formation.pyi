"""The native half of `formation` (Rust, PyO3): call it through the package's
functions, which give these their defaults and documentation."""

from typing import Any, Dict, List, Optional, Sequence, Union

BUILT_IN: List[str]

def scenario(name: str) -> Dict[str, Any]: ...
def simulate(
    scenario: Union[str, Dict[str, Any]],
    controllers: Sequence[str],
    seed: int,
    runs: int,
    duration: Optional[float] = None,
    followers: Optional[int] = None,
    safety: Optional[bool] = None,
    vision: Optional[str] = None,
    trace: bool = False,
    overrides: Optional[Dict[str, Any]] = None,
) -> Dict[str, Any]: ...
def studies() -> List[str]: ...
def run_study(
    kind: str,
    scenario: Union[None, str, Dict[str, Any]] = None,
    runs: int = 30,
    seed: int = 1,
    delays: Optional[Sequence[float]] = None,
) -> Dict[str, Any]: ...
def read_recording(path: str) -> Dict[str, Any]: ...
