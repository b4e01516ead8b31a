"""Per-product storage: the specification, its plans, the runs, each skill's parameters and outcome, the
world state at each skill's start and end (so a stopped run can be resumed), and an artefact folder.

Dissertation Sec. 3.1 ("Storage"): each product gets a dedicated storage place; data a skill produces is kept
in a tree that follows the task sequence and the skill hierarchy (`path`, e.g. ``"3/insert/InsertPart"``);
the world state at the beginning and end of every skill is stored for error recovery.

SQLite through SQLAlchemy by default (`sqlite:///out/flexasm.db`); any SQLAlchemy URL selects a server
database instead. Artefacts (recordings, figures) stay files, under `artefacts/<product>/<run>/`, and the
database keeps their paths.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from sqlalchemy import JSON, DateTime, ForeignKey, String, Text, create_engine, select
from sqlalchemy.exc import ArgumentError, DatabaseError, IntegrityError
from sqlalchemy.orm import DeclarativeBase, Mapped, Session, mapped_column

from flexasm.errors import ConfigError
from flexasm.world.state import WorldState


def _now() -> datetime:
    return datetime.now(timezone.utc)


class _Base(DeclarativeBase):
    pass


class ProductRow(_Base):
    __tablename__ = "products"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(128), unique=True)
    spec: Mapped[dict] = mapped_column(JSON)
    created: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=_now)


class PlanRow(_Base):
    __tablename__ = "plans"
    id: Mapped[int] = mapped_column(primary_key=True)
    product_id: Mapped[int] = mapped_column(ForeignKey("products.id"))
    plan: Mapped[dict] = mapped_column(JSON)
    created: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=_now)


class RunRow(_Base):
    __tablename__ = "runs"
    id: Mapped[int] = mapped_column(primary_key=True)
    product_id: Mapped[int] = mapped_column(ForeignKey("products.id"))
    plan_id: Mapped[int | None] = mapped_column(ForeignKey("plans.id"), nullable=True)
    mode: Mapped[str] = mapped_column(String(16))  # execute | simulate
    status: Mapped[str] = mapped_column(String(32), default="running")  # running | succeeded | failed | stopped
    started: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=_now)
    ended: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


class SkillRow(_Base):
    __tablename__ = "skills"
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id"))
    path: Mapped[str] = mapped_column(String(512))  # task step / skill hierarchy, "/"-separated
    skill: Mapped[str] = mapped_column(String(128))
    params: Mapped[dict] = mapped_column(JSON)
    outcome: Mapped[str | None] = mapped_column(String(64), nullable=True)  # None while it runs
    reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    artefacts: Mapped[dict] = mapped_column(JSON, default=dict)  # name -> path
    started: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=_now)
    ended: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)


class SnapshotRow(_Base):
    __tablename__ = "snapshots"
    id: Mapped[int] = mapped_column(primary_key=True)
    skill_id: Mapped[int] = mapped_column(ForeignKey("skills.id"))
    moment: Mapped[str] = mapped_column(String(8))  # start | end
    state: Mapped[dict] = mapped_column(JSON)


@dataclass(frozen=True)
class ResumePoint:
    """Where a stopped run goes on: the world state after the last finished skill, and what had finished."""

    world: WorldState | None  # None: nothing had finished (start from the beginning)
    done: tuple[str, ...]  # paths of the skills that ended, in order
    interrupted: str | None  # path of a skill that started and never ended (to be done again)


class ProductStore:
    """The storage of all products at one database URL, with artefacts under `artefacts`."""

    def __init__(self, url: str = "sqlite:///out/flexasm.db", artefacts: Path | None = None):
        try:
            if url.startswith("sqlite:///") and url != "sqlite:///:memory:":
                Path(url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
            self.engine = create_engine(url)
            _Base.metadata.create_all(self.engine)
        except (ArgumentError, DatabaseError, ImportError) as e:  # a bad URL, a file that is no database, a lock
            raise ConfigError("--db", url, f"cannot open the database ({' '.join(str(e).split())[:200]})") from None
        default = Path(url.removeprefix("sqlite:///")).parent if url.startswith("sqlite:///") else Path("out")
        self.artefacts = Path(artefacts) if artefacts is not None else default / "artefacts"

    # ---------------------------------------------------------------- products and plans
    def add_product(self, name: str, spec: dict, overwrite: bool = False) -> int:
        with Session(self.engine) as s:
            row = s.scalar(select(ProductRow).where(ProductRow.name == name))
            if row is not None and not overwrite:
                raise ConfigError("product", name, "is stored already; pass overwrite to replace its specification")
            if row is None:
                row = ProductRow(name=name, spec=spec)
                s.add(row)
            else:
                row.spec = spec
            try:
                s.commit()
            except IntegrityError:
                raise ConfigError("product", name, "is stored already") from None
            return row.id

    def _product(self, s: Session, name: str) -> ProductRow:
        row = s.scalar(select(ProductRow).where(ProductRow.name == name))
        if row is None:
            raise ConfigError("product", name, "is not stored (store it first)")
        return row

    def product(self, name: str) -> dict:
        with Session(self.engine) as s:
            return self._product(s, name).spec

    def products(self) -> list[str]:
        with Session(self.engine) as s:
            return sorted(s.scalars(select(ProductRow.name)))

    def add_plan(self, product: str, plan: dict) -> int:
        with Session(self.engine) as s:
            row = PlanRow(product_id=self._product(s, product).id, plan=plan)
            s.add(row)
            s.commit()
            return row.id

    def latest_plan(self, product: str) -> tuple[int, dict] | None:
        with Session(self.engine) as s:
            row = s.scalar(select(PlanRow).where(PlanRow.product_id == self._product(s, product).id)
                           .order_by(PlanRow.id.desc()))
            return None if row is None else (row.id, row.plan)

    # ---------------------------------------------------------------- runs and skills
    def start_run(self, product: str, plan_id: int | None, mode: str = "simulate") -> int:
        if mode not in ("execute", "simulate"):
            raise ConfigError("mode", mode, "must be 'execute' or 'simulate'")
        with Session(self.engine) as s:
            row = RunRow(product_id=self._product(s, product).id, plan_id=plan_id, mode=mode)
            s.add(row)
            s.commit()
            return row.id

    def end_run(self, run_id: int, status: str) -> None:
        with Session(self.engine) as s:
            row = s.get(RunRow, run_id)
            row.status, row.ended = status, _now()
            s.commit()

    def run_status(self, run_id: int) -> str:
        with Session(self.engine) as s:
            return s.get(RunRow, run_id).status

    def artefact_dir(self, product: str, run_id: int) -> Path:
        d = self.artefacts / product / str(run_id)
        d.mkdir(parents=True, exist_ok=True)
        return d

    def skill_started(self, run_id: int, path: str, skill: str, params: dict, world: WorldState) -> int:
        """A skill starts: its parameters and the world state as it finds it."""
        with Session(self.engine) as s:
            row = SkillRow(run_id=run_id, path=path, skill=skill, params=params)
            s.add(row)
            s.flush()
            s.add(SnapshotRow(skill_id=row.id, moment="start", state=world.snapshot()))
            s.commit()
            return row.id

    def skill_ended(self, skill_id: int, outcome: str, reason: str, world: WorldState,
                    artefacts: dict[str, str] | None = None) -> None:
        """A skill ends: its typed outcome, why, the world state it leaves, the paths of what it wrote."""
        with Session(self.engine) as s:
            row = s.get(SkillRow, skill_id)
            if row.outcome is not None:
                raise ConfigError("skill", row.path, f"ended already ({row.outcome})")
            row.outcome, row.reason, row.ended = outcome, reason, _now()
            row.artefacts = dict(artefacts or {})
            s.add(SnapshotRow(skill_id=skill_id, moment="end", state=world.snapshot()))
            s.commit()

    def skills(self, run_id: int) -> list[dict]:
        with Session(self.engine) as s:
            rows = s.scalars(select(SkillRow).where(SkillRow.run_id == run_id).order_by(SkillRow.id))
            return [{"path": r.path, "skill": r.skill, "params": r.params, "outcome": r.outcome, "reason": r.reason,
                     "artefacts": r.artefacts} for r in rows]

    def resume_point(self, run_id: int) -> ResumePoint:
        """Where to go on after a stop: the world state at the end of the last skill that ended."""
        with Session(self.engine) as s:
            rows = list(s.scalars(select(SkillRow).where(SkillRow.run_id == run_id).order_by(SkillRow.id)))
            done = [r for r in rows if r.outcome is not None]
            open_ = [r for r in rows if r.outcome is None]
            world = None
            if done:
                snap = s.scalar(select(SnapshotRow).where(SnapshotRow.skill_id == done[-1].id,
                                                          SnapshotRow.moment == "end"))
                world = WorldState.from_snapshot(snap.state)
            return ResumePoint(world, tuple(r.path for r in done), open_[-1].path if open_ else None)
