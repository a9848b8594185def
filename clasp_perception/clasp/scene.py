"""What a belief is conditioned on: per object, vision and robot evidence on the prior's grid.

Each object's grid is perception's (a window of it where the prior's grid spans less), moved onto
the prior's resolution and voxel size (priors.resample) and translated by whole voxels to where
the prior expects the object
(priors.placement), so decoded shapes, constraints and ground truth share one grid per object;
its T_world_grid is that grid's frame. Robot measurements arrive one at a time (paper eq. 1, 2): each adds
to the swept free space of every object and, if it ended in contact, adds one contact event with
a collision hypothesis set (CHS) per object (empty where the object's grid cannot explain it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from clasp_perception.clasp.groundtruth import GroundTruth, contacted_voxels, match_objects
from clasp_perception.clasp.metrics import occupied_centres
from clasp_perception.errors import ClaspError
from clasp_perception.perception.voxelize import known_occupied_from_points
from clasp_perception.priors.interface import ShapePrior
from clasp_perception.priors.placement import Placement, placed_view
from clasp_perception.priors.resample import hide_columns, orthographic_view, prior_window, view_to_prior, window_offset
from clasp_perception.robot.contact import Measurement
from clasp_perception.robot.model import RobotModel
from clasp_perception.robot.sweep import GridSweeper
from clasp_perception.types import ObjectObservation, invert_transform, transform_points

TORQUE_WEIGHT_SCALE = 0.01
"""The torque-residual scale of docs/results/aim (S = 0.01): clasp_weighted's weights, and how rerun
shades a CHS when the run has no --aim."""


@dataclass
class ObjectEvidence:
    """One object on the prior's (R, R, R) grid (frame T_world_grid, voxel_size m).

    known_occupied, vision_free: what the camera saw; view_occupied, view_free: the same as the
    prior's encoder reads it (priors.resample.orthographic_view); swept_free: what the robot swept
    so far (the paper's W_known_free, eq. 1, against which L_free and rejection check shapes),
    and camera free space first seen after the scene was built (Scene.update_view);
    chs: one (R, R, R) bool CHS per contact event of the scene (robot voxels at contact less swept
    and vision free space; empty if this grid cannot explain it); chs_residual: per contact event
    the (K,) float32 torque residuals (robot.chs) of its CHS's K voxels in flattened index order,
    or None where the CHS was not localized by torques; groundtruth: its true voxels
    where the log has them; true_contacts: per contact event the true voxels the robot touched
    (privileged information for the baselines that may use it); placement: the shift that moved
    perception's grid onto this one (priors.placement); window: the perception voxel where the
    window of it that the prior reads starts (priors.resample.prior_window; (0, 0, 0): all of it).
    """

    object_id: int
    T_world_grid: np.ndarray
    voxel_size: float
    known_occupied: torch.Tensor
    vision_free: torch.Tensor
    view_occupied: torch.Tensor
    view_free: torch.Tensor
    swept_free: torch.Tensor
    chs: list[torch.Tensor] = field(default_factory=list)
    chs_residual: list[torch.Tensor | None] = field(default_factory=list)
    groundtruth: torch.Tensor | None = None
    true_contacts: list[torch.Tensor] = field(default_factory=list)
    placement: Placement = Placement((0, 0, 0))
    window: tuple[int, int, int] = (0, 0, 0)

    def hypotheses(self, c: int) -> torch.Tensor:
        """(R, R, R) bool: CHS c less the free space swept since (eq. 2 against the current W_free)."""
        return self.chs[c] & ~self.swept_free

    def groundtruth_points(self) -> np.ndarray:
        """(M, 3) world centres of the true voxels."""
        return occupied_centres(self.groundtruth, self.voxel_size, self.T_world_grid)


@dataclass
class ContactRecord:
    """A contact event: the measurement it ended, its time (s), which objects' grids can explain
    it (non-empty CHS), and q (n,) rad, the configuration it stopped the robot at (None: evidence
    given as points)."""

    measurement: int
    t: float
    candidates: list[int]
    q: np.ndarray | None = None


def check_prior_holds(observation: ObjectObservation, prior: ShapePrior) -> None:
    """ClaspError unless the object's visible points lie inside the prior's grid."""
    extent = prior.resolution * prior.voxel_size
    points = transform_points(invert_transform(observation.T_world_grid), observation.points_world)
    if len(points) and (points.min() < -1e-9 or points.max() > extent + 1e-9):
        low, high = points.min(axis=0), points.max(axis=0)
        outside = [
            f"{name} from {lo:.3f} to {hi:.3f} m"
            for name, lo, hi in zip("xyz", low, high)
            if lo < -1e-9 or hi > extent + 1e-9
        ]
        below = int((points[:, 2] < -1e-9).sum())
        hint = (
            f"; {below} of {len(points)} points lie below the grid floor (the table), which depth noise along steep "
            "rays can cause"
            if below
            else ""
        )
        raise ClaspError(
            f"object {observation.object_id}: its visible points reach outside the grid along "
            f"{', '.join(outside)} (grid frame), but prior '{prior.name}' holds {prior.resolution}³ voxels of "
            f"{prior.voxel_size * 1000:g} mm = 0 to {extent:.3f} m per axis{hint}: use a prior with a larger grid"
        )


def hidden_columns(target: ObjectEvidence, others: list[ObjectEvidence]) -> torch.Tensor:
    """(R, R) bool: the columns (j, k) of target's grid that ``others`` hide (Scene._hide_occluded_columns)."""
    R = target.view_occupied.shape[1]
    seen = torch.nonzero(target.view_occupied)
    hidden = torch.zeros((R, R), dtype=torch.bool)
    if not len(seen):
        return hidden
    front = int(seen[:, 0].min())
    to_grid = invert_transform(target.T_world_grid)
    for other in others:
        world = occupied_centres(other.known_occupied, other.voxel_size, other.T_world_grid)
        index = transform_points(to_grid, world) / target.voxel_size
        j, k = np.floor(index[:, 1]).astype(np.int64), np.floor(index[:, 2]).astype(np.int64)
        keep = (index[:, 0] < front) & (j >= 0) & (j < R) & (k >= 0) & (k < R)
        hidden[torch.from_numpy(j[keep]), torch.from_numpy(k[keep])] = True
    return F.max_pool2d(hidden[None, None].float(), 3, stride=1, padding=1)[0, 0] > 0


class Scene:
    """The evidence of all objects; ``add_measurement`` takes one robot measurement.

    groundtruth (optional): the log's true objects, matched to observations by
    clasp.groundtruth.match_objects. model: the robot (needed for measurements). restrict,
    torque_tolerance: how a contact's CHS is built (robot.sweep.GridSweeper)."""

    def __init__(
        self,
        observations: list[ObjectObservation],
        prior: ShapePrior,
        groundtruth: GroundTruth | None = None,
        model: RobotModel | None = None,
        restrict: bool = True,
        torque_tolerance: float | None = None,
    ):
        if not observations:
            raise ClaspError("no objects were perceived: nothing to complete")
        self.prior, self.groundtruth = prior, groundtruth
        matches = match_objects(observations, groundtruth) if groundtruth is not None else {}
        self.objects: list[ObjectEvidence] = [self._evidence(obs, matches) for obs in observations]
        self._hide_occluded_columns()
        self.contacts: list[ContactRecord] = []
        self.measurements = 0
        self.last_measurement: int | None = None
        self.last_contact: ContactRecord | None = None  # the contact of the newest measurement
        self.notes: list[str] = []
        grids = {i: ((prior.resolution,) * 3, o.T_world_grid) for i, o in enumerate(self.objects)}
        self._sweeper = (
            GridSweeper(model, grids, prior.voxel_size, restrict, torque_tolerance) if model is not None else None
        )

    def _view(self, obs: ObjectObservation) -> tuple[torch.Tensor, torch.Tensor]:
        """(R, R, R) bool known-occupied / known-free of an observation on the prior's grid, not placed."""
        return view_to_prior(
            obs.known_occupied.values.cpu(),
            obs.known_free.values.cpu(),
            obs.voxel_size,
            self.prior.resolution,
            self.prior.voxel_size,
        )

    def _evidence(self, obs: ObjectObservation, matches: dict[int, int]) -> ObjectEvidence:
        """An observation's evidence on the prior's grid, placed where the prior expects it."""
        prior, R = self.prior, self.prior.resolution
        window = window_offset(obs, R, prior.voxel_size)
        obs = prior_window(obs, R, prior.voxel_size, window)
        check_prior_holds(obs, prior)
        occ, free = self._view(obs)
        placement, view_occ, view_free = placed_view(prior, *orthographic_view(occ))
        occ, free = placement.apply(occ), placement.apply(free)
        T_world_grid = placement.frame(obs.T_world_grid, prior.voxel_size)
        evidence = ObjectEvidence(
            obs.object_id,
            T_world_grid,
            prior.voxel_size,
            occ,
            free,
            view_occ,
            view_free,
            torch.zeros((R,) * 3, dtype=torch.bool),
            placement=placement,
            window=window,
        )
        if obs.object_id in matches:
            gt_id = matches[obs.object_id]
            evidence.groundtruth = self.groundtruth.voxels(gt_id, (R,) * 3, prior.voxel_size, T_world_grid)
        return evidence

    def add_object(self, obs: ObjectObservation) -> ObjectEvidence:
        """Adds an object first seen after the scene was built (clasp.live) and returns its
        evidence. The robot's free space counts on its grid from now on (earlier measurements are
        not kept to sweep it again); it has an empty CHS for every earlier contact."""
        matches = match_objects([obs], self.groundtruth) if self.groundtruth is not None else {}
        evidence = self._evidence(obs, matches)
        empty = torch.zeros_like(evidence.swept_free)
        evidence.chs = [empty] * len(self.contacts)
        evidence.chs_residual = [None] * len(self.contacts)
        if evidence.groundtruth is not None:
            evidence.true_contacts = [empty] * len(self.contacts)
        self.objects.append(evidence)
        self._hide_occluded_columns()
        if self._sweeper is not None:
            j = len(self.objects) - 1
            self._sweeper.grids[j] = (tuple(empty.shape), evidence.T_world_grid)
            self._sweeper.swept[j] = empty.clone()
        return evidence

    def update_view(self, j: int, obs: ObjectObservation) -> tuple[int, int]:
        """Fuses object j's grown front-end grids (frames seen after the scene was built) on its
        grid as placed at first: known-occupied and vision-free space grow, and the newly free
        voxels join swept_free, the free space that constrains shapes (module docstring of
        clasp.live). Returns (voxels newly free, voxels newly known occupied or free). The
        encoder's views stay as they were until :meth:`refresh_views`. Points that later frames
        place outside the grid are left out, not refused."""
        o = self.objects[j]
        window = prior_window(obs, self.prior.resolution, self.prior.voxel_size, o.window)
        occ, free = (o.placement.apply(g) for g in self._view(window))
        known = o.known_occupied | o.vision_free
        occupied = o.known_occupied | occ
        new_free = free & ~o.vision_free & ~occupied
        o.known_occupied, o.vision_free = occupied, o.vision_free | new_free
        o.swept_free = o.swept_free | new_free
        self.last_measurement, self.last_contact = None, None
        return int(new_free.sum()), int(((occupied | o.vision_free) & ~known).sum())

    def refresh_views(self) -> None:
        """The encoder's views of every object from its current known-occupied voxels, on its grid
        as placed at first (priors.resample.orthographic_view, and :meth:`_hide_occluded_columns`)."""
        for o in self.objects:
            o.view_occupied, o.view_free = orthographic_view(o.known_occupied)
        self._hide_occluded_columns()

    def _hide_occluded_columns(self) -> None:
        """For a prior that reads unknown columns (ShapePrior.unknown_columns), the columns of each
        object's view that another object hides become unknown (priors.resample.hide_columns):
        those (j, k) onto which another object's known-occupied voxel centres fall, projected
        along the grid's +x (the horizontal view direction: an orthographic stand-in for the
        camera's rays), from nearer the camera than the object's nearest known-occupied voxel,
        grown by one column for the rays' slant. Without it, such a column reads as free and the
        prior completes the object short of what the other one hides."""
        if not getattr(self.prior, "unknown_columns", False) or len(self.objects) < 2:  # duck-typed priors too
            return
        hidden = [hidden_columns(o, [other for other in self.objects if other is not o]) for o in self.objects]
        for o, columns in zip(self.objects, hidden):
            o.view_free = hide_columns(o.view_occupied, o.view_free, columns)

    def torque_localized(self, c: int) -> bool:
        """Whether contact c's CHS was localized by joint torques on some object's grid."""
        return any(o.chs_residual[c] is not None for o in self.objects)

    def aim_weights(self, c: int, scale: float, swept: bool = False) -> list[torch.Tensor]:
        """Per object, the log-weights (K_j,) float32 of contact c's CHS voxels on its grid (those
        of hypotheses(c), in flattened index order; with ``swept``, those of chs[c], the voxels
        swept since included) by how well one force there explains the joint torques:
        −½ ((r − r_min) / scale)², r the voxel's relative torque residual (robot.chs) and r_min
        the least over those voxels on every grid. 0 everywhere where the CHS was not localized by
        torques. CLASP's L_occ aims at the voxel of highest W · exp(weight) (clasp.projection,
        ProjectionConfig.aim); rerun shades the CHS by exp(weight) (clasp.run.log_scene)."""
        residuals, counts = [], []
        for o in self.objects:
            live = ~o.swept_free.reshape(-1)[o.chs[c].reshape(-1)]  # per CHS voxel: still a hypothesis
            live = torch.ones_like(live) if swept else live
            residuals.append(None if o.chs_residual[c] is None else o.chs_residual[c][live])
            counts.append(int(live.sum()))
        present = [r for r in residuals if r is not None and len(r)]
        least = min(float(r.min()) for r in present) if present else 0.0
        return [torch.zeros(n) if r is None else -0.5 * ((r - least) / scale) ** 2 for n, r in zip(counts, residuals)]

    @property
    def has_groundtruth(self) -> bool:
        return all(o.groundtruth is not None for o in self.objects)

    def add_measurement(self, m: Measurement) -> ContactRecord | None:
        """Adds a robot measurement; returns its contact event, if it ended in one."""
        if self._sweeper is None:
            raise ClaspError("this scene has no robot model: it cannot take robot measurements")
        vision_free = {i: o.vision_free for i, o in enumerate(self.objects)}
        added = self._sweeper.add(m, vision_free)
        self.notes += added.warnings
        t = float(m.contact.t) if m.contact is not None else None
        # swept_free also holds camera free space seen after the scene was built (update_view)
        swept = [added.swept[i] | o.swept_free for i, o in enumerate(self.objects)]
        q = None if m.contact is None else np.asarray(m.contact.q, dtype=np.float64)
        chs = added.chs and [added.chs[i] for i in range(len(self.objects))]
        residuals = added.residuals and [added.residuals.get(i) for i in range(len(self.objects))]
        return self.add_evidence(swept, chs, m.index, t, q, residuals)

    def add_point_evidence(
        self, swept_points: np.ndarray, chs_points: np.ndarray | None, measurement: int, t: float | None = None
    ) -> ContactRecord | None:
        """Adds one measurement's evidence given as world-frame points (m), e.g. from another
        stack's robot voxelizer (io.evidence): swept_points (N, 3) the robot's body passed through
        free of contact (added to each object's swept free space), chs_points (K, 3) the robot's
        points at contact (None: no contact). Per object its CHS is the voxels holding chs_points
        less the swept and vision free space, as :meth:`add_measurement` builds it."""
        swept, chs = [], None if chs_points is None else []
        for i, o in enumerate(self.objects):
            R = o.swept_free.shape[0]
            free = o.swept_free | known_occupied_from_points(swept_points, o.T_world_grid, R, o.voxel_size)
            swept.append(free)
            if chs is None:
                continue
            touched = known_occupied_from_points(chs_points, o.T_world_grid, R, o.voxel_size)
            hypotheses = touched & ~(free | o.vision_free)
            if not hypotheses.any():
                self.notes.append(
                    f"contact of measurement {measurement}, object {i} at t={t or 0.0:.3f} s: "
                    "empty collision hypothesis set on this grid"
                )
            chs.append(hypotheses)
        return self.add_evidence(swept, chs, measurement, t)

    def add_evidence(
        self,
        swept: list[torch.Tensor],
        chs: list[torch.Tensor] | None,
        measurement: int,
        t: float | None = None,
        q: np.ndarray | None = None,
        residuals: list[torch.Tensor | None] | None = None,
    ) -> ContactRecord | None:
        """Adds one measurement's evidence given as grids: per object the cumulative swept free
        space (R, R, R) bool and, for a contact, its CHS (R, R, R) bool (None: no contact), the
        configuration q (n,) rad it stopped the robot at (None: not known) and per object the
        torque residual of each voxel ((R, R, R) float, read at the CHS voxels only; None: the CHS
        was not localized)."""
        self.measurements += 1
        self.last_measurement, self.last_contact = measurement, None
        for o, free in zip(self.objects, swept):
            o.swept_free = free
        if chs is None:
            return None
        residuals = residuals or [None] * len(chs)
        for o, hypotheses, r in zip(self.objects, chs, residuals, strict=True):
            o.chs.append(hypotheses)
            o.chs_residual.append(None if r is None else r.reshape(-1)[hypotheses.reshape(-1)].float())
            if o.groundtruth is not None:
                o.true_contacts.append(contacted_voxels(o.groundtruth, hypotheses))
        record = ContactRecord(measurement, t or 0.0, [i for i, h in enumerate(chs) if h.any()], q)
        self.contacts.append(record)
        self.last_contact = record
        return record
