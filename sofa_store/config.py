"""Defaults of the SOFA store, one place for each (paper §3.3 and §4, ../shared/DESIGN.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class StoreConfig:
    # --- visual dictionary (vocabulary tree, paper §4) ---
    t_k: float = 0.9  # k = t_k * w leaves for w features of all photos; high = precision over recall
    depth: int = 3  # levels of the hierarchical k-means; branching K = ceil(k ** (1 / depth))
    kmeans_iters: int = 4  # Lloyd iterations per node (few: the tree only has to be a consistent partition)
    kmeans_train_max: int = 60_000  # training subsample per node (first level is the only big one)
    kmeans_leaf_iters: int = 1  # Lloyd iterations at the last level (its groups hold ~K points)
    kmeans_train_per_center: int = 8  # deeper nodes train on at most this many points per centre
    seed: int = 0  # all randomness of the dictionary (subsampling, k-means++ seeds)
    build_threads: int = 2  # a rebuild fits pair geometry and matches bridges on this many threads (numpy
    #                         and OpenCV release the GIL; the results are merged in order: the same store)
    min_photos_to_build: int = 2  # the dictionary is built automatically once this many photos are in
    # --- rebuild policy (when the tree no longer fits, see Store.add_photo) ---
    auto_rebuild: bool = True  # rebuild inside add_photo when the policy below says so
    rebuild_growth: float = 1.5  # rebuild when photos >= growth * photos the tree was trained on ...
    rebuild_min_new: int = 4  # ... and at least this many photos were added since
    rebuild_fit_drop: float = 0.5  # or when the recent photos' share of worded features falls below
    #                                this fraction of the share measured at build time
    rebuild_fit_window: int = 5  # number of recent incremental photos averaged for the fit test
    batch_incremental_max: int = 2  # add_photos batches up to this size go photo by photo (geometric
    #                                 check, warm-started ranks); larger bursts: one quantisation and
    #                                 one rank solve, cleaning at the next rebuild (cheaper from ~3 on)
    # --- word cleaning (geometry; decides SOFA quality, DESIGN.md) ---
    word_radius: float = 0.2  # a feature joins its leaf's word only within this distance of the centroid
    #                            (unit-norm RootSIFT; a 2-feature word then has descriptors < ~0.4 apart)
    min_photos_per_word: int = 2  # a word is a scene point seen in at least this many photos
    geo_check: bool = True  # reject word observations that contradict a per-pair fundamental matrix
    geo_min_shared: int = 20  # check a photo pair only when it shares at least this many words
    geo_max_partners: int = 8  # per photo, check at most this many partners (those sharing most words)
    geo_incr_partners: int = 4  # partners checked for one incremental photo (keeps an ingest fast)
    geo_threshold_px: float = 3.0  # MAGSAC threshold on the epipolar (Sampson) error, pixels
    geo_max_iters: int = 2000  # MAGSAC iterations per pair
    geo_confidence: float = 0.999  # MAGSAC confidence
    geo_min_inlier_share: float = 0.15  # a pair whose F keeps fewer inliers than this is ignored
    link_min_shared: int = 10  # a word links two photos only through pairs sharing at least this many
    #                             words (after the geometric check; fewer are as often look-alike
    #                             textures as the same scene, and too few to verify); cut until stable
    bridge: bool = True  # after the cut, match photos outside the largest linked group directly
    #                      against it (descriptor matching + F) and add the verified matches as words
    bridge_coarse: int = 400  # features per photo (largest scales) for picking the partners to match
    bridge_partners: int = 3  # partners matched in full per bridged photo (most coarse votes)
    bridge_features: int = 1500  # features per photo (largest scales) in the full matching
    bridge_ratio: float = 0.8  # ratio test of the direct matching (both ways, mutual nearest neighbours)
    bridge_min_inliers: int = 15  # a bridge needs at least this many F inliers ...
    bridge_min_inlier_share: float = 0.3  # ... and this share of the matches
    bridge_max_photos: int = 30  # at most this many photos bridged per rebuild (largest groups first)
    rank_clean: bool = True  # after a first rank fit, drop observations with large rank residuals
    rank_clean_sigma: float = 3.0  # drop residuals beyond this many robust sigmas (MAD * 1.4826)
    rank_clean_min: float = 0.02  # ... but never drop residuals below this share of the photo width
    # --- rank aggregation ---
    aggregator: str = "lsq"  # "lsq" (robust sparse least squares, default) or "markov" (paper §3.3.2)
    lsq_rounds: int = 4  # alternations of (ranks, offsets) / (per-photo scale) with Huber IRLS weights
    lsq_huber: float = 1.5  # Huber threshold in robust sigmas of the residuals
    lsq_iter_lim: int = 150  # lsqr iterations per round
    incr_rounds: int = 3  # local alternations for a new photo (warm start)
    markov_time_limit_s: float = 60.0  # the reference chain stops here; the rest is ordered by the last y
    markov_power_iters: int = 100  # power iterations per removed state (stops earlier at steady state)
    markov_tol: float = 1e-9  # L1 change of the distribution that counts as steady state
    features_on_demand: bool = True  # a file store keeps photos' descriptors in the file, read when
    #                                  a rebuild or a query needs them (sofa_store.ondemand): ~85%
    #                                  of a photo's features out of memory
    descriptor_cache_mb: float = 32.0  # ... and keeps at most this much of them cached (~128 photos
    #                                    of 2,000 features: guidance's neighbourhood of a look)
    sofa_persist_every: int = 10  # write the SOFA state every this many ingests (and on close); photos
    #                               and words are written at every ingest, ranks replayed on reopen
    # --- intervals (paper §3.3.3) ---
    interval_decile: float = 0.1  # interval = [median of first decile, median of last decile]

    def word_radius_d2(self) -> float:
        """word_radius as a squared distance in uint8 descriptor units (unit norm ~ 510); inf = no limit."""
        r = self.word_radius
        return float("inf") if not math.isfinite(r) or r <= 0 else float((r * 510.0) ** 2)
