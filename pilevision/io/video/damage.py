"""Which decoded frames damage spoils.

A damaged packet's frame (and the frames that depend on it, which the decoder then drops)
must still get a row: packet errors are held, by the packet's frame index, until the output
shows which frames are missing. A frame that does not come out with no error since the last
good one is no picture (an N-VOP: "the same as before"), not damage: no row.

Damage the decoder conceals: it outputs the frame (and the frames predicted from it) with
status ok, patched from neighbours (v 6-28 % off on such frames). It is told to refuse
damaged data instead (``err_detect=explode``: such a packet's frame then fails to decode,
as above), and a frame it still marks corrupt fails. Either taints the frames after it up
to the next keyframe: failed rows. Where the packets carry pts (``by_pts``) that is reckoned
in decode order: the frames fed to the decoder after the damage up to the next keyframe's
packet (``taint``), and an open GOP's leading pictures after that keyframe (fed after it,
shown before it: their references are in the damaged GOP). In output order alone
(``chain``, also kept) a keyframe decoded before the damage but shown after it ended the
taint: frames predicted from the damaged one came out ok with wrong pictures, 3-29 DN off.
"""

from __future__ import annotations

import collections


class DamageTracker:
    """The damage seen in one decode and the frames it taints.

    Feed it every packet as it goes to the decoder (:meth:`fed`), each packet the decoder
    refuses (:meth:`refused`) and each frame it marks corrupt (:meth:`corrupt`); ask it about
    every other frame that comes out (:meth:`verdict`).

    Parameters
    ----------
    by_pts : bool
        The packets carry pts that place them (the decode-order reckoning applies).
    after_seek : bool
        The decode starts at a keyframe sought to (not at the start of the file).

    Attributes
    ----------
    errors : dict
        Frame index -> why, for frames whose packet was refused and that have not come out
        (or been given their failed row) yet.
    """

    #: packets remembered for the decode-order reckoning
    RECENT = 256

    def __init__(self, *, by_pts: bool, after_seek: bool = False) -> None:
        self.by_pts = by_pts
        self.after_seek = after_seek
        self.errors: dict[int, str] = {}
        self.chain: str | None = None        # output order: taints until a keyframe is out
        self.taint: str | None = None        # decode order: taints packets until a keyframe
        self.lead: tuple | None = None       # (keyframe pts, taint) for leading pictures
        self.tainted: dict = {}              # pts of frames fed while tainted -> why
        self.start_key = None                # pts of the first keyframe fed
        self.recent: collections.deque = collections.deque(maxlen=self.RECENT)
        self.n_keys = 0                      # keyframe packets fed

    @property
    def damaged(self) -> bool:
        """Refused packets whose frames are still unaccounted for."""
        return bool(self.errors)

    def fed(self, pts, is_key: bool) -> None:
        """A packet goes to the decoder (decode order)."""
        if not self.by_pts or pts is None:
            return
        if is_key:
            if self.start_key is None:
                self.start_key = pts
            self.n_keys += 1
            self.lead = (pts, self.taint) if self.taint is not None else None
            self.taint = None
        elif self.taint is not None:
            self.tainted[pts] = self.taint
        elif self.lead is not None and pts < self.lead[0]:
            self.tainted[pts] = self.lead[1]
        self.recent.append((pts, is_key))

    def refused(self, index: int, pts, *, covered: int, lag: int, reason: str) -> None:
        """The decoder refused the packet of frame ``index`` (pts ``pts``).

        ``covered``: the indices below it already have rows (an error there is not held);
        ``lag``: how many packets late a frame-threaded decoder may report it (0 when
        decoding on one thread); ``reason``: the decoder's words.
        """
        why = (f"predicted from a frame that could not be decoded (frame {index} or "
               "just before it), with no keyframe between")
        # Not for the first keyframe's leading pictures (predicted from the GOP before it,
        # which was not decoded; no later frame is), nor in the first GOP after a seek:
        # there, on an open GOP, H.264's decoder refuses the first P-frame's packet and then
        # puts out every frame intact, that one too (an undamaged open-GOP file failed
        # frames in every segment). There the output-order reckoning alone applies, as
        # where packets carry no pts.
        exempt = (self.start_key is not None and pts is not None
                  and pts < self.start_key) or (self.after_seek and self.n_keys <= 1)
        if not exempt:
            self.taint = why
        if self.by_pts and lag and not exempt:
            # frame threads report it up to ``lag`` packets late: the packets fed just
            # before may be the damaged one's or predicted from it
            for p, key in list(self.recent)[-lag - 1:-1]:
                if not key:
                    self.tainted.setdefault(p, why)
        if index >= covered:
            self.errors[index] = f"damaged: the decoder refused its data ({reason})"
            self.chain = why

    def corrupt(self, index: int, pts) -> None:
        """Frame ``index`` (pts ``pts``) came out marked corrupt: the frames predicted from
        it are tainted (those fed after it up to the next keyframe, and those still to
        come)."""
        chain = (f"predicted from frame {index}, which the decoder reports "
                 "damaged, with no keyframe between")
        self.chain = chain
        if not self.by_pts:
            return
        after = False
        for p, key in self.recent:
            if after and key:
                break
            if after:
                self.tainted.setdefault(p, chain)
            after = after or p == pts
        else:
            if after and self.taint is None:
                self.taint = chain

    def verdict(self, pts, is_key: bool) -> str | None:
        """Why a frame that came out intact (pts ``pts``) is nevertheless spoilt, or None
        when it is good (which ends the output-order taint). Either reckoning fails a frame:
        a frame-threaded decoder reports damage a few packets late, where the decode order
        alone misses frames."""
        why = self.tainted.pop(pts, None) if self.by_pts else None
        if why is None and self.chain is not None and not is_key:
            why = self.chain
        if why is None:
            self.chain = None
        return why

    def take_error(self, index: int) -> str | None:
        """The held error of frame ``index``, forgotten (None if there is none)."""
        return self.errors.pop(index, None)

    def nearby(self) -> str | None:
        """One held error (the oldest), to say why frames around it did not come out."""
        return next(iter(self.errors.values()), None)
