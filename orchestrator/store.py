"""The campaign result store: one SQLite file in WAL mode in the campaign folder.

Every finished flight is one committed row, so killing the campaign at any instant loses
at most the flights in progress, and a rerun skips what is stored. Each configuration's
fingerprint (its scenario, controller, backend and the code version) is stored with it: a
rerun with a changed configuration under the same name is refused instead of mixing
results. A flight's row holds its KPIs, whether and when it diverged and why (``diverged_cause``,
docs/design.md §8); a store written before causes were recorded judged its flights by the position
rule alone and is refused (:data:`SCHEMA_CHANGES`), never mixed with flights judged by the full rule.
"""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path
from typing import Any, Iterable

KPI_NAMES = ("e_p", "e_a", "u_n", "u_e")


class StoreError(RuntimeError):
    pass


_MISSING = object()


def _busy(exc: sqlite3.OperationalError) -> bool:
    text = str(exc).lower()
    return "locked" in text or "busy" in text


def differences(old: Any, new: Any, path: str = "") -> list[str]:
    """What changed between two fingerprints, one ``dotted.key: old -> new`` per leaf that differs."""
    if isinstance(old, dict) and isinstance(new, dict):
        out: list[str] = []
        for k in sorted(set(old) | set(new)):
            sub = f"{path}.{k}" if path else str(k)
            a, b = old.get(k, _MISSING), new.get(k, _MISSING)
            if a is _MISSING:
                out.append(f"{sub} added")
            elif b is _MISSING:
                out.append(f"{sub} removed")
            else:
                out += differences(a, b, sub)
        return out
    return [] if old == new else [f"{path}: {old!r} -> {new!r}"]


APPLICATION_ID = 0x54454448  # "TEDH": marks a SQLite file as a campaign store (PRAGMA application_id)
_TABLES = {"configs", "flights"}
FLIGHT_COLUMNS = ("config", "idx", "seed", *KPI_NAMES, "diverged", "diverged_at", "diverged_cause", "samples", "wall")
SCHEMA_CHANGES = {
    "diverged_cause": "written before divergence causes were recorded: its flights were judged by the position "
                      "rule alone (||p - p_r|| > diverge_distance), not by the attitude and ground rules "
                      "(docs/design.md §8), so a tumbling flight may be stored as not diverged",
}
"""Columns of the flights table added after its first version, and what a store without one means."""
_OPEN_DEADLINE = 60.0  # [s] to wait for other processes that open the same fresh store


class Store:
    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreError(f"cannot create the campaign folder {self.path.parent}: {exc.strerror or exc}; "
                             "choose another --out folder") from None
        if self.path.exists() and not self.path.is_file():
            raise StoreError(f"{self.path} is not a file; choose another --out folder")
        deadline = time.monotonic() + _OPEN_DEADLINE
        while True:
            try:
                self._open()
                return
            except sqlite3.OperationalError as exc:
                # another process is creating the same fresh store (switching it to WAL takes an
                # exclusive lock that SQLite's busy timeout does not always wait for): retry
                self._close_quietly()
                if _busy(exc) and time.monotonic() < deadline:
                    time.sleep(0.05)
                    continue
                raise StoreError(f"{self.path} is not a usable campaign store ({exc}); "
                                 "choose another --out folder") from None
            except sqlite3.DatabaseError as exc:
                self._close_quietly()
                raise StoreError(f"{self.path} is not a usable campaign store ({exc}); "
                                 "choose another --out folder") from None

    def _open(self) -> None:
        self.db = sqlite3.connect(self.path, timeout=30.0)
        tables = {r[0] for r in self.db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        app = self.db.execute("PRAGMA application_id").fetchone()[0]
        legacy = app == 0 and tables == _TABLES  # a store written before the application id
        if tables and not legacy and (app != APPLICATION_ID or not tables <= _TABLES):
            raise sqlite3.DatabaseError(f"a SQLite file of something else (tables {sorted(tables)})")
        check = self.db.execute("PRAGMA quick_check").fetchone()[0]
        if check != "ok":
            raise sqlite3.DatabaseError(f"damaged: {check}")
        if "flights" in tables:
            self._check_columns()
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=NORMAL")
        self.db.executescript(f"""
            BEGIN IMMEDIATE;
            PRAGMA application_id = {APPLICATION_ID};
            CREATE TABLE IF NOT EXISTS configs (name TEXT PRIMARY KEY, fingerprint TEXT NOT NULL);
            CREATE TABLE IF NOT EXISTS flights (
                config TEXT NOT NULL, idx INTEGER NOT NULL, seed INTEGER NOT NULL,
                e_p REAL, e_a REAL, u_n REAL, u_e REAL,
                diverged INTEGER NOT NULL, diverged_at REAL, diverged_cause TEXT, samples INTEGER NOT NULL,
                wall REAL NOT NULL, PRIMARY KEY (config, idx));
            COMMIT;
        """)

    def _check_columns(self) -> None:
        """Refuse a store whose flights table lacks a column added since (:data:`SCHEMA_CHANGES`)."""
        have = [r[1] for r in self.db.execute("PRAGMA table_info(flights)")]
        for col, meaning in SCHEMA_CHANGES.items():
            if col not in have:
                n = self.db.execute("SELECT COUNT(*) FROM flights").fetchone()[0]
                self._close_quietly()
                raise StoreError(f"{self.path} has no {col} column: it was {meaning}; its {n} flights cannot be "
                                 "mixed with new ones: use a new --out folder (or delete this one to fly them "
                                 "again under the current rule)")
        if tuple(have) != FLIGHT_COLUMNS:
            self._close_quietly()
            raise StoreError(f"{self.path}: its flights table has the columns {have}, not {list(FLIGHT_COLUMNS)}; "
                             "choose another --out folder")

    def _close_quietly(self) -> None:
        db = getattr(self, "db", None)
        if db is not None:
            try:
                db.close()
            except sqlite3.Error:
                pass

    def close(self) -> None:
        self.db.close()

    def register(self, name: str, fingerprint: dict) -> None:
        """Record a configuration, or refuse it when the stored one differs."""
        fp = json.dumps(fingerprint, sort_keys=True)
        with self.db:  # insert-if-new and read back in one transaction: two campaigns starting together agree
            self.db.execute("INSERT OR IGNORE INTO configs VALUES (?, ?)", (name, fp))
            row = self.db.execute("SELECT fingerprint FROM configs WHERE name = ?", (name,)).fetchone()
        if row[0] != fp:
            changes = differences(json.loads(row[0]), json.loads(fp))
            raise StoreError(f"configuration {name!r} in {self.path} was run with different settings "
                             f"({'; '.join(changes)}); use a new --out folder for the new settings")

    def done(self, name: str) -> set[int]:
        return {r[0] for r in self.db.execute("SELECT idx FROM flights WHERE config = ?", (name,))}

    def add(self, name: str, idx: int, seed: int, kpis: dict, wall: float) -> None:
        with self.db:  # one transaction per flight
            self.db.execute(
                f"INSERT OR IGNORE INTO flights VALUES ({', '.join('?' * len(FLIGHT_COLUMNS))})",
                (name, idx, seed, *(kpis.get(k) for k in KPI_NAMES), int(bool(kpis["diverged"])),
                 kpis.get("diverged_at"), kpis.get("diverged_cause"), int(kpis["samples"]), float(wall)))

    def rows(self, name: str, runs: int | None = None) -> list[dict]:
        q = "SELECT * FROM flights WHERE config = ?" + (" AND idx < ?" if runs is not None else "") + " ORDER BY idx"
        cur = self.db.execute(q, (name, runs) if runs is not None else (name,))
        cols = [c[0] for c in cur.description]
        return [dict(zip(cols, r)) for r in cur.fetchall()]

    def configs(self) -> Iterable[str]:
        return [r[0] for r in self.db.execute("SELECT name FROM configs ORDER BY name")]
