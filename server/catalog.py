"""The scenario catalogue: the bundled scenario files plus uploaded ones (in memory, and in the run
store's ``scenarios`` table when the service has a store, so they survive a restart), within limits on
the number of uploads, the size of one and their total size.

What is read back from the store is validated like an upload; a stored scenario that no longer
validates is skipped with a warning, never loaded half-way.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

from nav_core.scenario import Scenario, ScenarioError, bundled_scenarios, load_scenario, parse_scenario

from .errors import ConflictError, FieldError, NotFoundError
from .run_store import RunStore

logger = logging.getLogger("nfatc.service")

MAX_UPLOADS = 200                       # uploaded scenarios kept
MAX_UPLOAD_BYTES = 4 * 1024 * 1024      # one uploaded scenario, as JSON
MAX_UPLOAD_TOTAL = 64 * 1024 * 1024     # all uploaded scenarios together


def _size(scenario: Scenario) -> int:
    return len(scenario.model_dump_json(exclude_none=True))


class ScenarioCatalog:
    """Bundled scenario files plus uploaded ones (in memory, and in ``store`` if given)."""

    def __init__(self, store: RunStore | None = None, max_uploads: int = MAX_UPLOADS,
                 max_upload_bytes: int = MAX_UPLOAD_BYTES, max_upload_total: int = MAX_UPLOAD_TOTAL):
        self._lock = threading.Lock()
        self._uploaded: dict[str, tuple[Scenario, str]] = {}
        self._sizes: dict[str, int] = {}
        self.max_uploads, self.max_upload_bytes, self.max_upload_total = max_uploads, max_upload_bytes, max_upload_total
        self._parsed: dict[Path, tuple[float, Scenario]] = {}
        self.store = store
        if store is not None:
            for record in store.scenarios():
                try:
                    scenario = parse_scenario(store.get_scenario(record.name), source=f"stored scenario {record.name}")
                except ScenarioError as error:
                    logger.warning("skipping stored scenario %s: %s", record.name, error)
                    continue
                self._uploaded[record.name] = (scenario, "stored")
                self._sizes[record.name] = _size(scenario)

    def _bundled(self, path: Path) -> Scenario:
        mtime = path.stat().st_mtime
        cached = self._parsed.get(path)
        if cached is None or cached[0] != mtime:
            cached = (mtime, load_scenario(path))
            self._parsed[path] = cached
        return cached[1]

    def entries(self) -> list[dict[str, str]]:
        out = []
        with self._lock:
            for name, path in bundled_scenarios().items():
                try:
                    out.append({"name": name, "description": self._bundled(path).description, "source": "bundled"})
                except (ScenarioError, OSError) as error:
                    logger.debug("bundled scenario %s does not load: %s", name, error)
            for name, (scenario, source) in sorted(self._uploaded.items()):
                out.append({"name": name, "description": scenario.description, "source": source})
        return out

    def names(self) -> list[str]:
        return [entry["name"] for entry in self.entries()]

    def get(self, name: str) -> Scenario:
        with self._lock:
            if name in self._uploaded:
                return self._uploaded[name][0]
            path = bundled_scenarios().get(name)
            if path is not None:
                return self._bundled(path)
        raise NotFoundError("scenario", f"no scenario named {name!r}")

    def add(self, scenario: Scenario) -> dict[str, str]:
        size = _size(scenario)
        if size > self.max_upload_bytes:
            raise FieldError("body", f"the scenario is {size} bytes as JSON; an upload may have at most "
                             f"{self.max_upload_bytes}")
        with self._lock:
            if scenario.name in self._uploaded or scenario.name in bundled_scenarios():
                raise ConflictError("name", f"a scenario named {scenario.name!r} already exists")
            if len(self._uploaded) >= self.max_uploads:
                raise ConflictError("name", f"the store holds its limit of {self.max_uploads} uploaded scenarios")
            total = sum(self._sizes.values()) + size
            if total > self.max_upload_total:
                raise ConflictError("body", f"uploaded scenarios would take {total} bytes; the store's limit is "
                                    f"{self.max_upload_total}")
            source = "uploaded"
            if self.store is not None:        # committed before it is listed (put_scenario flushes)
                self.store.put_scenario(scenario.name, scenario.model_dump(mode="json", exclude_none=True), "uploaded")
                source = "stored"
            self._sizes[scenario.name] = size
            self._uploaded[scenario.name] = (scenario, source)
        return {"name": scenario.name, "description": scenario.description, "source": source}
