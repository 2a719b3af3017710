"""Who is who: naming identical ring detections after the model's markers, in stages of one job each.

- **Tracking** (:meth:`Associator.track`): the model's markers projected at the last estimate are
  matched to the detections by an optimal assignment (Hungarian, scipy) inside a gate smaller than half
  the distance between any two predicted markers, so two markers can never swap. When a marker has
  several detections inside its gate (a spurious point next to a ring), distance does not decide: each
  candidate is fitted with the other named markers and the best fit wins; if another fits as well
  (chi-square margin with the detector's noise), the marker is left unnamed rather than guessed.
- **Start-up** (:meth:`Associator.search`), with no initial guess, in time and memory polynomial in
  the number of detections:

  1. *base poses*: from the rings' own 3D, ordered triples of detections whose pairwise distances
     match those of a triple of base markers (tolerance from the rings' depth) are fitted rigidly
     (Kabsch); from centres alone (no 3D), quadruples whose fourth point sits where the affine
     coordinates of coplanar base markers put it, solved by PnP. The base namings they imply are tried
     those naming most markers first, then by their markers' distances to their rings (a marker left
     out costing twice the inlier distance); an over-determined one leaves one ring out, or two, until
     it fits the noise (a base ring hidden behind an arm, with the arm's ring where it would be), only
     the subsets whose rings' own 3D distances match their markers' being solved.
  2. *growth along the kinematic tree*: from each base pose, the joint-dependent markers are added a
     link at a time, the link with the fewest unknown joints first: its loci are drawn (in the compiled
     core) over the joints no named ring observes, and over those the named rings leave loose (their
     covariance spreads the link's markers by more than 6 px), the others at the solution so far, so a
     limb's segment is found along its own joint once its parent is named. The link's assignments to
     the free rings (facing the camera, at their own depth, a missing marker costing the gate) are each
     solved with everything named (Levenberg-Marquardt), dropping the link's rings a robust solve puts
     off; the link is named only if one assignment fits clearly better than the others, its rings
     over-determine the joints they newly observe or that the named rings fix to no better than their
     range (a waist seen only through a leg), they raise the residual by no more than the noise over
     that redundancy (chi-square: an arm's ring before a hip does not stand in for a hidden pelvis
     ring), every joint of its chain is then checked by a redundant ring, and, when they over-determine
     it barely, no other link not named yet and as loose fits them (a leg crossing the other). A named
     link unnames the other links' markers it hides and is tried again with their rings (the chest's
     hidden marker named after the forearm's ring before it). A link left unnamed is tried again when
     more is known of its chain.
  3. *links in pairs*: after half the budget, the best namings found are grown on, the best first. A
     link its own rings cannot fix (one ring on a shoulder's three joints fits anywhere along a curve,
     one on a waist's two at a point or two) is named with its child's rings: the parent's joint values
     that put its markers exactly on free rings (a few spread over each way of putting them there,
     solved onto them) each start the child's loci over the child's own joints, and the pair is named
     when it over-determines the joints of both by two coordinates at least and passes the rules of a
     link (clearly best, chi-square, not contested, no named ring hidden, every joint checked).
  4. *ranking*: the naming that explains most markers with the lowest residual, every named ring
     facing the camera, wins; if another naming explains as many markers within the ambiguity margin
     the answer is ``ambiguous``.

  The search stops at a budget of solved hypotheses and of CPU time per frame, or a few base poses after
  a decisive naming (every ring in view named, or with the rings' 3D half of them at least, fitting the
  noise); a frame whose budget ran out before a decisive naming was found is ``lost``, and the next
  search resumes with the hypotheses that were not tried.

The stages, one module each: :mod:`~vvstrack.naming.tracking` (prediction and gating),
:mod:`~vvstrack.naming.base_poses` and :mod:`~vvstrack.naming.base_namings` (step 1),
:mod:`~vvstrack.naming.loci`, :mod:`~vvstrack.naming.links` and :mod:`~vvstrack.naming.growth` (step 2),
:mod:`~vvstrack.naming.chained` (step 3), :mod:`~vvstrack.naming.rules` (the acceptance rules),
:mod:`~vvstrack.naming.fit` (solving a naming), :mod:`~vvstrack.naming.search` (the driver and its
budget); :class:`Associator` is their facade.
"""

from __future__ import annotations

from .associator import Associator
from .results import Association, Naming

__all__ = ["Association", "Associator", "Naming"]
