"""Defaults of the peer side, one place for each (frozen dataclasses, a comment on each field).

Sections: features (store helper), guidance (guidance helper), live tracker/overlay (live helper),
network (network helper).
"""

from __future__ import annotations

from dataclasses import dataclass

# --- features -------------------------------------------------------------------------------


@dataclass(frozen=True)
class FeatureConfig:
    max_features: int = 4000  # SIFT keypoints kept per photo (strongest first); herz-jesus gives ~3.8k
    contrast_threshold: float = 0.04  # OpenCV SIFT contrastThreshold (lower -> more, weaker keypoints)
    edge_threshold: float = 10.0  # OpenCV SIFT edgeThreshold (higher -> keeps more edge-like keypoints)
    sigma: float = 1.6  # OpenCV SIFT Gaussian sigma of octave 0
    n_octave_layers: int = 3  # OpenCV SIFT layers per octave
    max_side: int = 0  # downscale so the longer side is at most this (0 = keep size); keypoints in input px
    descriptor_scale: float = 510.0  # RootSIFT component v in [0, 0.5] -> uint8 round(v * 510) (255 ~ 0.5)


# --- guidance -------------------------------------------------------------------------------


@dataclass(frozen=True)
class GuidanceConfig:
    """Two-view geometry, epipolar point transfer and the planner (paper 3.1-3.3), peer/guidance."""

    ratio: float = 0.8  # Lowe ratio of descriptor matches (view <-> photo, I_d <-> photo)
    f_threshold_px: float = 1.5  # MAGSAC++ threshold of F, pixels
    min_f_inliers: int = 25  # F inliers for a photo to overlap the view "enough for a reliable F"
    max_f_candidates: int = 6  # photos we estimate F against per step (best SOFA/word overlap first)
    max_support: int = 4  # photos in a supporting set (paper: < 5); chosen for crossing angles
    words_first: bool = True  # F from shared words alone when they suffice (fast); else descriptor matching
    words_first_inliers: int = 60  # inliers F from words alone must keep to be trusted
    min_support: int = 2  # lines needed to transfer a point
    min_final_support: int = 3  # lines an intermediate point needs, unless they cross well (next field)
    min_final_conditioning: float = 0.2  # ... a 2-line intermediate point is taken when its conditioning reaches this
    max_final_sigma: float = 0.03  # a final answer's std along its weakest direction, share of the view width ...
    max_final_sigma_rel: float = 0.15  # ... or share of its distance from the view centre (far outside the view)
    final_min_side_vote: float = 0.5  # ... and its supports' vote on in front / behind at least this one-sided
    inter_sigma: float = 0.05  # an intermediate point's std along its weakest direction, share of the width ...
    inter_sigma_rel: float = 0.25  # ... or share of its distance from the view centre
    max_link_photos: int = 24  # photos linked at most in a step that finds no intermediate point among the first
    graph_min_shared: int = 0  # > 0: intermediate words must be nearer the target in the overlap graph; 0: paper
    side_fallback: bool = True  # no rank-box word usable: any shared word on B_T's side (planner._toward_side)
    side_candidates: int = 8  # ... of this many passing words, the one leading farthest that way
    side_max_offset: float = 1.0  # ... offsets beyond this share of the view width count as this (less sure)
    chain_turn: bool = True  # K known: which way to turn from rotations chained to the target's photos (chain.py)
    chain_min_shared: int = 10  # ... photos sharing at least this many SOFA words may be a hop of a chain
    chain_max_verify: int = 24  # ... new photo-photo F verified per step at most (cached for the session)
    chain_min_yaw: float = 30.0  # ... its yaw overrides the ranks' side from this many degrees (no rank side: a third)
    chain_max_photos: int = 2000  # ... stores with more photos: no chains (the word graph is a dense P x P matrix)
    rank_margin: float = 0.05  # intermediate candidates: the B_c..B_T rank box widened by this (SOFA rank noise)
    target_min_f_inliers: int = 20  # I_d <-> photo F inliers to look for the target in that photo
    target_min_local: int = 8  # local correspondences agreeing on the target's affine map
    target_radius: float = 0.18  # neighbourhood of the target used to map it, share of the photo diagonal
    target_max_photos: int = 12  # photos matched directly against I_d (most shared words first)
    propagate_rounds: int = 8  # hops the target is carried photo-to-photo beyond those matched to I_d
    target_propagate_photos: int = 48  # photos that may receive the target: I_d's best-overlapping photos, then
    #   grown from them along shared words. All of them (256) reached the photos near Bob's seat on park1 pair 8,
    #   but carried look-alikes too: urban2 pairs 1 and 3 then claimed success off target, 3x the setup time.
    #   96 (with the pin rule): park1 pairs 4 and 8 succeed but 1 and 5 fail, park3 the same, 2x the time
    target_sparse_below: int = 8  # fewer photos than this hold the target after setup (leaves not counted):
    #   carry it on through the rest of the store before the first step (0: never). park3 pair 9: 4 of the 48
    #   held it; through all 206 it reached 14, up to 7 hops on and 4-24 px from the truth, the photos near
    #   Bob's seat among them; park3 10/12 -> 11/12, the other scenes the same; such a setup takes 2x longer
    target_sparse_photos: int = 256  # ... at most this many photos (grown from those holding it)
    carry_on_photos: int = 12  # a step without a final answer: carry the target on to this many more photos
    #   (those the view overlaps that do not hold it, and the photos on the way to them; session._carry_on).
    #   park1 pairs 4 and 8 (Bob next to the target, no final answer) then succeed: 11/12 from 9/12
    carry_on_max_hops: int = 2  # ... at most this many hops from the photos found from I_d: with 8, park2
    #   pairs 1 and 2 claimed success off target (locations 6-8 hops out, 130-170 px off)
    target_rank_photos: int = 5  # I_d with no ranked word near the target: its rank from this many photos holding it
    target_pin_deg: float = 6.0  # a target carried photo to photo (or found from I_d by a few matches'
    #   similarities) needs a second epipolar line crossing its first at this angle or more (0: any agreeing
    #   line; affine fits that no line at an angle can pin are kept as leaves; see
    #   peer.guidance.target._checked and pinned_direct):
    #   within target_check_px of both lines it may still slide 8 px / sin(6 deg) = 77 px, 5% of a diagonal.
    #   Measured against 3 deg on the park scenes: the same successes, one false success claim fewer
    target_check_px: float = 8.0  # a target carried photo to photo must lie this near its epipolar line (0: no check)
    line_inlier_px: float = 6.0  # EPT inlier band near the view, pixels
    line_inlier_rel: float = 0.02  # ... widened by this share of the point's distance from the view centre
    max_candidates: int = 60  # intermediate words tried per step (sorted by d(B)) before giving up
    max_steps: int = 8  # captured views in one session before it stops ("too many steps")
    carry_final: bool = True  # a view without a precise transfer keeps the last final answer, tracked into it
    target_min_similar: int = 3  # too few matches near the target for an affine: this many 1-match similarities agree
    target_min_f_inliers_similar: int = 12  # I_d <-> photo F inliers for that consensus (affine: target_min_f_inliers)
    target_similar_scale_gap: float = 1.0  # ... only between photos whose scales differ this much (1: any; 1.5 helped
    #                                        one herz-jesus case, 3.6% -> 1.5%, but lost park1 pair 4's final answer)
    target_near_k: int = 3  # a target located in a photo needs this many of its matches near it (0: no check) ...
    target_near_share: float = 0.06  # ... within this share of that photo's diagonal (farther: another depth)
    early_final_sigma: float = 0.03  # stop linking the target's photos once 3 lines give sigma <= this x width
    #   (0: link them all). Table 1 with it: 12, 12, 12, 9, 9, 8 of 12 (without: 12, 12, 12, 9, 8, 8), ~10% less CPU
    early_final_pin_deg: float = 6.0  # ... and two of those lines cross at this angle or more: lines 2-3 deg
    #   apart may agree by chance to a few px and say sigma 8 px while the point lies 70 px along them
    #   (herz-jesus case 02, re-aimed: the steep line of a farther photo, not yet linked, fixes it)
    seed: int = 0  # RANSAC / MAGSAC seed
    coarse_match: bool = True  # view<->photo matching only within shared top vocabulary-tree nodes (~5x faster)
    coarse_view_nodes: int = 6  # top nodes each view feature is searched in (6: F as accurate as exact; 3: a bit less)

# --- live tracker and overlay ---------------------------------------------------------------


@dataclass(frozen=True)
class TrackerConfig:
    """Frame-to-frame tracker of the live preview (paper 3.4), peer/live/tracker.py."""

    work_width: int = 640  # frames are converted to grey and downscaled to this width (px) before tracking
    max_corners: int = 500  # Shi-Tomasi corners detected on a keyframe (more: less drift, 300 drifted 2x)
    corner_quality: float = 0.005  # goodFeaturesToTrack qualityLevel (relative to the strongest corner)
    corner_min_distance: int = 10  # minimum distance between detected corners, work-scale px
    lk_window: int = 15  # KLT window side, work-scale px
    lk_levels: int = 3  # KLT pyramid levels above the base (covers fast pans of ~8% of the width per frame)
    fb_max_error: float = 1.0  # forward-backward KLT check: max round-trip error, work-scale px
    ransac_threshold: float = 1.5  # homography RANSAC reprojection threshold, work-scale px
    min_inliers: int = 15  # fewer homography inliers than this: the frame is lost (update returns None)
    min_inlier_ratio: float = 0.4  # lower share of inliers among tracked points: lost
    redetect_below: int = 330  # fewer live points: new keyframe (early, so H is not extrapolated far)
    redetect_coverage: float = 0.35  # or when live points' bounding box covers less of the frame than this
    compensate_exposure: bool = True  # match the keyframe's grey gain/offset to each frame (photo vs preview)
    rotation_slack: float = 0.05  # K given: rotation model while its rms residual <= (1 + this) x the H's
    self_calibrate: bool = True  # without K: estimate f at keyframe switches, then use the rotation model
    calibrate_min_deg: float = 6.0  # smallest turn since the keyframe that gives a focal estimate, degrees


@dataclass(frozen=True)
class OverlayConfig:
    """The overlay drawn on the live preview and THE centre region (one definition for the project).

    The centre region is the central `centre_fraction` of the width and of the height: a point is
    centred when |x - W/2| <= centre_fraction/2 * W and |y - H/2| <= centre_fraction/2 * H (with the
    default 0.2: |dx| <= 0.1 W and |dy| <= 0.1 H). Success of a guidance (paper 5) is the true
    projection of P_T inside this region of the final view.
    """

    centre_fraction: float = 0.2  # side of the centre region as a share of the frame width and height
    circle_radius: int = 14  # radius of the circle marking the point, px at 1280 width (scaled)
    arrow_margin: int = 40  # arrow tip distance from the frame border, px at 1280 width
    arrow_length: int = 160  # arrow length, px at 1280 width
    line_thickness: int = 2  # epipolar lines, px at 1280 width
    inlier_colour: tuple[int, int, int] = (0, 200, 0)  # BGR green: inlier epipolar lines
    outlier_colour: tuple[int, int, int] = (0, 0, 230)  # BGR red: outlier epipolar lines
    point_colour: tuple[int, int, int] = (0, 220, 255)  # BGR yellow: circle and arrow
    centred_colour: tuple[int, int, int] = (0, 255, 0)  # BGR green: circle, box and text once centred
    box_colour: tuple[int, int, int] = (255, 255, 255)  # BGR white: centre region box

# --- network --------------------------------------------------------------------------------


@dataclass(frozen=True)
class NetworkConfig:
    mode: str = "peer"  # Zenoh mode: "peer" (mesh), "client" (phones behind a router), "router"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)  # endpoints to listen on; loopback, any free port
    connect: tuple[str, ...] = ()  # endpoints of seeds/routers to connect to
    multicast: bool = False  # multicast scouting; off: these machines have no multicast (DESIGN.md)
    gossip: bool = True  # gossip scouting: peers that share only a seed find each other through it
    shared_memory: bool = False  # Zenoh shared-memory transport; off: in a 20-peer loopback mesh it took
    #                              each process to ~376 MB peak RSS (pools of every peer mapped) vs ~33 MB
    catchup_timeout_s: float = 10.0  # how long a catch-up query waits for the replies of one peer
    look_timeout_s: float = 120.0  # how long the requester of a look waits for final results
    max_guidance_steps: int = 8  # captured views a responder uses at most before it gives up
    overlay_width: int = 320  # width of the overlay JPEG sent back in guidance updates, pixels
    overlay_quality: int = 70  # JPEG quality of that overlay
    photo_jpeg_quality: int = 90  # JPEG quality of published photos
    keep_jpegs: bool = True  # write received JPEGs next to the store (<db>.photos/); off for crowds
    status_interval_s: float = 0.5  # at most one status-file write per this interval
    ingest_batch_max: int = 256  # messages the ingest thread takes from its queue at once; the photos
    #                              among them go into the store in ONE transaction (Store.add_photos)
    background_rebuild: bool = True  # dictionary rebuilds in a background thread after a burst (the
    #                                  store answers from the current dictionary meanwhile); False:
    #                                  inside add_photos as the store's policy says
    rebuild_debounce_s: float = 1.0  # a due rebuild starts once no photo has arrived for this long
    settle_rebuild: bool = True  # also rebuild photos added since the last rebuild once quiet, so that
    #                              replicas with the same photos end with the same words and ranks
    settle_gap_factor: float = 2.0  # ... but at most one settle rebuild per this many x its duration
    look_wait_rebuild_s: float = 60.0  # a responder (after "accepted") waits up to this for a due or
    #                                    running rebuild, so guidance does not run on an interim dictionary
    serve_copies: bool = True  # serve every photo this replica holds on copy/<me>/... and list them
    #                            in PeerInfo.held: late joiners get the photos of peers that have left
    guidance_yield_s: float = 0.25  # photos first: while the replica ingests, each store read of a
    #                                 guidance session waits up to this for the ingest to go idle
    #                                 (one GIL: a session computing beside a burst halved its rate)
    guidance_yield_budget_s: float = 5.0  # ... at most this much waiting per look request (0: never wait)
    guidance_nice: int = 10  # the guidance thread's CPU niceness added to the process's (Linux, per
    #                          thread; 0: as the process): ingest keeps the CPU during a long setup
