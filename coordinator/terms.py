"""Terms: which coordinator's word counts, without I/O.

A term names one coordinator's reign over one view: `term = epoch·256 + coordinator id`,
so two coordinators that take over at the same moment (the two sides of a partition) never
share a term, and every term a robot has heard can be outranked by a newer epoch.

Rules (Raft's, with the coordinator as the leader):
- Every robot keeps the highest term it has heard (`heard`), from its teammates' inputs and
  from the plans it follows, and sends it with every measurement.
- Only a coordinator opens a term: when it starts coordinating, when its view changes, or
  when a member reports a term at or above its own. The last rule is what heals: a robot
  that comes back from a freeze, a partition or local planning with a term from elsewhere
  is outranked by its coordinator within the step the coordinator hears it, instead of
  rejecting that coordinator's plans for good.
- A lone robot (cut off) names its local estimate with a term of its own (`solo`), a view
  of itself, but does not raise its fence: back in range it may still follow its team's
  term, which its deputy kept while it was away (coordinator.election).
- A member applies a plan only when its term is not older than the newest plan term it has
  applied or opened itself (`fence`): a deposed coordinator that thaws cannot steer it.
  Members never raise the fence from what teammates merely claim, so a member that hears a
  measurement its coordinator has not yet heard is not fenced off for it.
"""

from __future__ import annotations

from dataclasses import dataclass

# Robot ids fit in 8 bits (the wire protocol allows 256 robots).
TERM_ID_BITS = 8


def epoch_of(term: int) -> int:
    return term >> TERM_ID_BITS


def owner_of(term: int) -> int:
    """The coordinator that opened `term`."""
    return int(term) & ((1 << TERM_ID_BITS) - 1)


def plan_rank(term: int, sender: int) -> tuple[int, bool, int]:
    """Which of several plans for one step a member applies: the newest term; within a
    term, its own coordinator's over a deputy's stand-in (sent under the same term while
    the coordinator is silent); then the higher sender id, so every member picks alike."""
    return int(term), owner_of(term) == sender, sender


def pick_plan(heard, me: int, leader: int | None, accepts) -> tuple[tuple | None, list]:
    """Of the plans heard for one step, `[(sender, plan)]`, the one robot `me` applies:
    it names `me`, it is of the coordinator `leader` that `me` elected (None: any), its
    term is not fenced off (`accepts(term)`), then the best `plan_rank`. Returns
    `((rank, sender, plan) or None, [(sender, plan) refused for a stale term])`."""
    best, stale = None, []
    for sender, p in heard:
        if me not in p.commands:
            continue
        if leader is not None and owner_of(p.term) != leader:
            continue  # a plan of another coordinator than the one it elected
        if not accepts(p.term):
            stale.append((sender, p))
            continue
        rank = plan_rank(p.term, sender)
        if best is None or rank > best[0]:
            best = (rank, sender, p)
    return best, stale


def displaces(new, held) -> bool:
    """Whether a message for one (kind, sender, step) replaces the one held: any newer copy,
    but never one of an older term (a deposed coordinator's late re-send must not undo
    what its sender has since sent under a newer term). For `transport.mailbox.Mailbox`."""
    return getattr(new, "term", 0) >= getattr(held, "term", 0)


def next_term(above: int, coordinator: int) -> int:
    """The first term of `coordinator` that outranks `above`."""
    return ((epoch_of(above) + 1) << TERM_ID_BITS) | coordinator


@dataclass
class Terms:
    """One robot's terms."""

    robot: int
    heard: int = 0  # highest term heard anywhere (sent with this robot's measurements)
    fence: int = 0  # newest term of a plan it applied or opened; older plans are refused
    opened: int = -1  # the term this robot opened as coordinator of `view`, −1 when none
    view: tuple[int, ...] = ()  # the view it coordinates under `opened`

    def hear(self, term: int) -> None:
        self.heard = max(self.heard, int(term))

    def _open(self, view: tuple[int, ...]) -> bool:
        """A new term for `view` when it has none, its view changed, or it heard a newer
        term; whether it opened one."""
        if self.opened >= 0 and view == self.view and self.heard <= self.opened:
            return False
        self.opened = next_term(max(self.heard, self.fence), self.robot)
        self.view = view
        self.hear(self.opened)
        return True

    def coordinate(self, view: tuple[int, ...]) -> tuple[int, bool]:
        """This robot coordinates `view` this step: its term, and whether it is new."""
        new = self._open(view)
        if new:
            self.fence = max(self.fence, self.opened)
        return self.opened, new

    def solo(self) -> int:
        """Cut off: a term of its own names its local estimate. The fence stays the team's:
        raising it made a coordinator back from a one-step jam refuse the plan its deputy
        made for it under its own term."""
        self._open((self.robot,))
        return self.opened

    def follow(self, term: int) -> None:
        """It applies a plan of `term` (the caller checked `accepts`); a coordinator applying
        its own plan keeps coordinating."""
        if int(term) != self.opened:
            self.opened, self.view = -1, ()
        self.hear(term)
        self.fence = max(self.fence, int(term))

    def accepts(self, term: int) -> bool:
        return int(term) >= self.fence

    @property
    def current(self) -> int:
        """The term this robot acts under: the one it opened, else the one it follows."""
        return self.opened if self.opened >= 0 else self.fence
