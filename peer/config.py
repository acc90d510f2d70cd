"""Defaults of the peer side, one place for each (frozen dataclasses, a comment on each field).

Sections: features (store helper), guidance (guidance helper), live tracker/overlay (live helper),
network (network helper).
"""

from __future__ import annotations

from dataclasses import dataclass

# --- features -------------------------------------------------------------------------------


@dataclass(frozen=True)
class FeatureConfig:
    # THE default of features per photo (SIFT keypoints kept, strongest first) for every command:
    # store build, peer, web, guide's views, and demo/crowd. herz-jesus gives ~3.8k; guide's measured
    # accuracy on the real photo sets (lund-door ~1% of the width) is with this value.
    max_features: int = 4000
    contrast_threshold: float = 0.04  # OpenCV SIFT contrastThreshold (lower -> more, weaker keypoints)
    edge_threshold: float = 10.0  # OpenCV SIFT edgeThreshold (higher -> keeps more edge-like keypoints)
    sigma: float = 1.6  # OpenCV SIFT Gaussian sigma of octave 0
    n_octave_layers: int = 3  # OpenCV SIFT layers per octave
    max_side: int = 0  # downscale so the longer side is at most this (0 = keep size); keypoints in input px
    descriptor_scale: float = 510.0  # RootSIFT component v in [0, 0.5] -> uint8 round(v * 510) (255 ~ 0.5)
    # Memory: OpenCV SIFT doubles the image for its first octave and keeps every float32 Gaussian
    # and DoG layer, ~225 bytes per input pixel (+208 MB for one 1280 x 720 view). A larger image is
    # cut into tiles of at most tile_side px (plus tile_margin px of context each side, so that
    # keypoints in a tile's core see what they would see in the whole image) and the strongest
    # max_features over all tiles are kept: on a 1280 x 720 world render 99.6% of the keypoints are
    # the same as untiled, at ~2/5 of the peak (+82 MB instead of +208). 0: never tile. Off by
    # default: the accuracy tables (Table 1, the real sets) were measured untiled this session, and
    # the 0.4-0.7% of features that change moved one carried target 10.4 px in the planner test
    # (bound 10 px); turn it on (640) where memory matters more, once those tables are re-run with it.
    tile_side: int = 0  # px of a tile's core (origins multiples of 64 px keep every octave's pixel grid)
    tile_margin: int = 96  # px of context around a tile's core


# --- guidance -------------------------------------------------------------------------------


@dataclass(frozen=True)
class GuidanceConfig:
    """Two-view geometry, epipolar point transfer and the planner (paper 3.1-3.3), peer/guidance.

    Every default of peer/guidance lives here; docs/guidance-notes.md says what was measured for
    the values that came from experiments. "Width" is the view's width, "diagonal" a photo's.
    """

    # --- linking a view to stored photos (peer.guidance.link) ---
    ratio: float = 0.8  # Lowe ratio of descriptor matches (view <-> photo, I_d <-> photo)
    f_threshold_px: float = 1.5  # MAGSAC++ threshold of F, px
    min_f_inliers: int = 25  # F inliers for a photo to overlap the view "enough for a reliable F"
    max_f_candidates: int = 6  # photos holding the target linked per step (best word overlap first)
    words_first: bool = True  # F from shared words alone when they suffice (fast); else descriptor matching
    words_first_inliers: int = 60  # inliers an F from words alone must keep to be trusted
    coarse_match: bool = True  # view <-> photo matching only within shared top vocabulary-tree nodes (~5x faster)
    coarse_view_nodes: int = 6  # top nodes each view feature is searched in (6: F as accurate as exact)
    max_link_photos: int = 24  # photos linked at most in a step that finds no intermediate point among the first
    seed: int = 0  # RANSAC / MAGSAC seed
    # --- supporting sets and the transfer (peer.guidance.support) ---
    max_support: int = 4  # photos in a supporting set (paper: < 5); chosen for their crossing angles
    min_support: int = 2  # lines needed to transfer a point
    min_final_support: int = 3  # lines before the early stop may end the linking of the target's photos
    line_inlier_px: float = 6.0  # EPT inlier band near the view, px
    line_inlier_rel: float = 0.02  # ... widened by this share of the point's distance from the view centre
    # --- when a transfer of the target is a final answer (peer.guidance.planner) ---
    max_final_sigma: float = 0.03  # a final answer's std along its weakest direction, share of the width ...
    max_final_sigma_rel: float = 0.15  # ... or share of its distance from the view centre (far outside the view)
    final_line_angle_err: float = 0.0  # lines' direction error, rad: far final std + dist x it / sin(crossing); 0: off
    final_min_side_vote: float = 0.5  # ... and its supports' in front / behind vote at least this one-sided
    early_final_sigma: float = 0.03  # stop linking the target's photos once 3 lines give std <= this x width (0: never)
    early_final_pin_deg: float = 6.0  # ... and two of those lines cross at this many degrees or more
    carry_final: bool = True  # a view without a precise transfer keeps the last final answer, tracked into it
    view_min_local: int = 12  # local matches that place the target directly in the view (I_d or an exact photo)
    # --- intermediate points (paper 3.2, 3.3.3) ---
    inter_sigma: float = 0.05  # an intermediate point's std along its weakest direction, share of the width ...
    inter_sigma_rel: float = 0.25  # ... or share of its distance from the view centre
    rank_margin: float = 0.05  # the B_c..B_T rank box widened by this (SOFA rank noise), rank units
    max_candidates: int = 60  # intermediate words tried per step (sorted by d(B)) before giving up
    graph_min_shared: int = 0  # > 0: intermediate words must be nearer the target in the overlap graph; 0: paper
    side_fallback: bool = True  # no rank-box word usable: any shared word on B_T's side (planner._toward_side)
    side_candidates: int = 8  # ... of this many passing words, the one leading farthest that way
    side_max_offset: float = 1.0  # ... offsets beyond this share of the width count as this (less sure)
    # --- the way to turn from chained rotations (peer.guidance.chain; needs K) ---
    chain_turn: bool = True  # K known: which way to turn from rotations chained to the target's photos
    chain_min_shared: int = 10  # ... photos sharing at least this many SOFA words may be a hop of a chain
    chain_max_verify: int = 24  # ... new photo-photo F verified per step at most (cached for the session)
    chain_min_yaw: float = 30.0  # ... its yaw overrides the ranks' side from this many degrees (no rank side: a third)
    chain_max_photos: int = 2000  # ... stores with more photos: no chains (the word graph is a dense P x P matrix)
    # --- locating the target in store photos (peer.guidance.target) ---
    target_min_f_inliers: int = 20  # I_d <-> photo F inliers to look for the target in that photo
    target_min_local: int = 8  # local correspondences agreeing on the target's affine map (from I_d)
    target_k_near: int = 16  # correspondences nearest the target an affine map is fitted to
    target_affine_px: float = 4.0  # RANSAC threshold of that affine (F inliers or descriptor matches), px
    target_words_affine_px: float = 6.0  # ... of the affine from the words seen near the target in I_d, px
    target_radius: float = 0.18  # neighbourhood of the target used to map it, share of the diagonal
    target_max_photos: int = 12  # photos matched directly against I_d (most shared words first)
    target_min_similar: int = 3  # too few matches for an affine: this many 1-match similarities must agree
    target_min_f_inliers_similar: int = 12  # I_d <-> photo F inliers for that consensus
    target_similar_scale_gap: float = 1.0  # ... only between photos whose scales differ this much (1: any)
    target_similar_tol: float = 0.012  # ... estimates within this share of the diagonal agree
    target_similar_min_tol_px: float = 6.0  # ... but never less than this many px (matched to I_d)
    target_near_k: int = 3  # a located target needs this many of its matches near it (0: no check) ...
    target_near_share: float = 0.06  # ... within this share of that photo's diagonal (farther: another depth)
    target_rank_photos: int = 5  # I_d with no ranked word near the target: its rank from this many photos holding it
    # --- carrying the target photo to photo (peer.guidance.target.propagate, TargetCarrier) ---
    propagate_rounds: int = 8  # hops the target is carried photo to photo beyond those matched to I_d
    propagate_min_local: int = 10  # local matches agreeing on the affine of one photo-to-photo hop
    propagate_ratio: float = 0.85  # Lowe ratio of the descriptor matches of such a hop
    target_propagate_photos: int = 48  # photos that may receive the target at setup (I_d's best, then grown)
    target_sparse_below: int = 8  # fewer photos hold it after setup (leaves not counted): carry on (0: never)
    target_sparse_photos: int = 256  # ... through at most this many photos (grown from those holding it)
    carry_on_photos: int = 12  # a step without a final answer: carry the target on to this many more photos
    carry_on_max_hops: int = 2  # ... at most this many hops from the photos found from I_d
    target_pin_deg: float = 6.0  # a carried target needs a second epipolar line crossing its first at this (deg)
    target_check_px: float = 8.0  # a carried target must lie this near its epipolar line, px (0: no check)
    check_max_refs: int = 4  # photos holding the target a carried location is checked against, at most
    one_photo_step: bool = True  # no supporting set, no word: the way to turn from one linked photo holding the target
    target_pin_image_dest: bool = True  # I_d an image, not a store photo: its similarity-only locations pinned too
    # --- the session ---
    max_steps: int = 8  # captured views in one session before it stops ("too many steps")
    # --- evidence before a success claim (peer.guidance.confirm; docs/guidance-notes.md) ---
    confirm: bool = True  # a final answer in the centre region is confirmed before "success" (else "unconfirmed")
    confirm_min_f_inliers: int = 15  # view <-> I_d F inliers to look for the target directly (as MatchConfig's F)
    confirm_window: float = 0.3  # ... matches within this share of I_d's diagonal map it (park1 s0 faced 3/6; 0.15: 2)
    confirm_k_near: int = 24  # ... of them the nearest this many (a window as small as the texture allows)
    confirm_min_local: int = 8  # ... at least this many agreeing on the local affine (as target_min_local)
    confirm_affine_px: float = 4.0  # ... RANSAC threshold of that affine, px (as target_affine_px)
    confirm_bootstrap: int = 32  # ... resamples of its inliers giving the located target's std
    confirm_max_sigma: float = 0.02  # ... that std at most this share of the width (a fifth of the region's half)
    confirm_sigma_k: float = 2.0  # the located target +- this many std inside the centre region: confirmed
    confirm_guided: bool = True  # ... plus I_d's features near the target matched along their epipolar lines
    confirm_guided_band_px: float = 2.0  # ... candidates this near the line, px (F's threshold 1.5 + JPEG)
    confirm_guided_scale: float = 1.6  # ... scale ratio within this factor of the F inliers' median
    confirm_guided_angle_deg: float = 25.0  # ... orientation change within this of the F inliers' mean, degrees
    confirm_via_photos: int = 4  # no location from I_d itself: through this many of the view's supporting photos
    confirm_closest_k: int = 8  # the matches this near the target must agree with its local map (0: no check)
    confirm_supports: bool = False  # no direct location: agreeing lines of photos matched to I_d confirm. Off: those
    #                                 photos' locations come from the same kind of local map and share its
    #                                 depth error along Alice's ray, so their lines (and I_d's) agree on it
    confirm_min_support: int = 3  # ... this many lines must agree (when on)
    confirm_max_reaims: int = 2  # the target found off the centre: Bob is led there at most this many times
    # The two below are off: merged with the wide search (planner) they gave one false success claim
    # in the browser closed loop (park1 pair 1, CI of 2026-12-25: claimed, P_T not centred); each
    # branch alone gave none. The confirmation rule that was validated on 84 held-out runs stays.
    confirm_reaim_border: bool = False  # ... so too when located inside the region but too near its border to confirm
    confirm_report_located: bool = False  # a confirmed claim answers the evidence's location, not the transfer's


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
    unconfirmed_colour: tuple[int, int, int] = (0, 140, 255)  # BGR orange: box, point and text of "unconfirmed"

# --- network --------------------------------------------------------------------------------


@dataclass(frozen=True)
class NetworkConfig:
    mode: str = "peer"  # Zenoh mode: "peer" (mesh), "client" (phones behind a router), "router"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)  # endpoints to listen on; loopback, any free port
    connect: tuple[str, ...] = ()  # endpoints of seeds/routers to connect to
    rendezvous: str = "tcp/127.0.0.1:7447"  # with neither --listen nor --connect: the first peer on this
    #                                         machine listens here, later ones connect to it ("off": none;
    #                                         env HAVEALOOK_RENDEZVOUS overrides, tests use their own)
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
    # Memory (glibc malloc, peer.net.memory): a peer frees big transient arrays (SIFT pyramids,
    # distance blocks, decoded photos) from many threads; glibc's dynamic mmap threshold grows to
    # the largest freed block (up to 32 MB) and keeps later ones in per-thread arenas that are not
    # given back. A fixed threshold maps every block >= it apart (given back at free), fewer arenas
    # bound the fragmentation, and a trim at each heartbeat returns what the heap keeps free
    # (tests/peer/net/test_memory_settings.py: 160 MB freed by a worker thread, 60 MB kept without).
    malloc_mmap_threshold: int = 1 << 20  # bytes; 0: glibc's dynamic threshold
    malloc_arena_max: int = 2  # 0: glibc's default (8 x cores)
    malloc_trim: bool = True  # malloc_trim(0) at every heartbeat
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
    ingest_queue_max: int = 4096  # verified photo/features messages waiting for the ingest thread; more: dropped
    #                               (counted; anti-entropy fetches them again)
    ingest_queue_max_bytes: int = 512 * 1024 * 1024  # ... and their bytes
    sender_rate: float = 400.0  # photo/features messages per second one sender (envelope origin) may have
    #                             ingested, token bucket; more: dropped (counted)
    sender_burst: float = 4000.0  # ... bucket size (a peer publishing a folder at once)
    reject_log_level: str = "WARNING"  # level of the rejection lines (an asker that reports a wrong secret
    #                                    in one line of its own: INFO, so that line stands alone)
    max_skew_s: float = 120.0  # a message sealed more than this from the receiver's clock is stale
    max_pending_looks: int = 64  # look requests waiting for the guidance thread; more: dropped (counted)
    seen_requests: int = 4096  # request ids remembered (a look runs once per request id; cancels)
    info_queries_per_s: float = 20.0  # PeerInfo queries on presence tokens appearing, at most (token bucket)
    guidance_nice: int = 10  # the guidance thread's CPU niceness added to the process's (Linux, per
    #                          thread; 0: as the process): ingest keeps the CPU during a long setup
    shared_rebuild: bool = True  # rebuild once, share the result: the lowest id among the replicas holding
    #                              the same photos computes a rebuild, the others fetch, check and install it
    #                              (peer.net.shared_rebuild); off: every replica computes its own
    shared_wait_s: float = 10.0  # a replica waits this long for the builder's generation before computing
    #                              its own (the fallback) ...
    shared_wait_per_photo_s: float = 0.25  # ... plus this per photo of the set (a 200-photo rebuild of 800
    #                                        features each took 8 s alone on these machines: 60 s leaves room)
    shared_wait_cap_factor: float = 10.0  # ... that wait restarts while the builder says it is computing (its
    #                                       progress), up to this many times the limit in all
    shared_elect_s: float = 3.0  # a peer with fewer photos whose set changed this recently is catching up:
    #                              still a candidate builder (it holds the set in a moment)
    shared_fetch_timeout_s: float = 120.0  # how long the parts of an offered generation may take to arrive (20
    #                                        peers fetching 14 MB each from one builder took 60 s at load 100)
    shared_spot_photos: int = 3  # own photos re-quantised with a received tree (the spot check)
    shared_spot_tolerance: float = 0.02  # share of their words that may differ (sofa_store.generation_wire:
    #                                      ~0.1% land on a sibling leaf, bridges re-word a few; forgeries most)
    shared_setup: bool = True  # set up once, share it: one responder of a look (elected by the request id among
    #                            the replicas holding the same photos) computes the guidance setup and puts it;
    #                            the others install it (peer.net.responder); off: each computes its own
    guidance_pair_cache: int = 2048  # photo-photo F's a responder keeps from one look's session for the next
    #                                  on the same store (a pure memo; ~20 kB each; 0: none): a 200-photo setup
    #                                  took 3.2 s CPU cold, 1.5-1.6 s for other I_d's after three looks
    shared_setup_wait_s: float = 30.0  # a responder waits this long for the elected builder's setup (a 200-photo
    #                                    setup took 3.6 s CPU alone) before computing its own (the fallback)
    generation_part_bytes: int = 4 * 1024 * 1024  # a shared generation travels in parts of this size (each a
    #                                               signed message, fragmented by Zenoh like a photo)
    generation_compress_level: int = 1  # zlib level of a shared generation (1: the word rows shrink ~4x; 0: none)
    status_kendall: bool = False  # the status file's "store" block with the Kendall figures (Store.stats): off, a
    #                               peer then never imports scipy.stats (~42 MB resident each) nor spends ~0.2 s a
    #                               generation on them (`havealook store` shows them)
