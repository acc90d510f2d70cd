"""Frame-to-frame tracker of the live preview (paper 3.4): H mapping the captured view into each frame.

While the user turns the camera, preview frames are related by homographies (pure rotation). The
tracker keeps H_ref->key (reference = the captured view, key = the current keyframe) and tracks
Shi-Tomasi corners of the keyframe into each new frame with pyramidal KLT (initialised from the
previous frame's positions, so per-frame motion is what KLT solves, yet the positions refer to the
keyframe and do not random-walk frame after frame), checked forward-backward, and fits
H_key->frame with RANSAC. Its product is H_ref->frame = H_key->frame H_ref->key. When too few
corners survive or they cover too little of the frame, the current frame becomes the new keyframe
(compose, re-detect). Everything runs on a grey frame downscaled to TrackerConfig.work_width.

With K known the motion model is a rotation (3 degrees of freedom, H = K R K^-1 fitted to the
inliers' rays), which drifts less than a free homography over long sweeps; a frame whose rotation
fit is clearly worse than the homography (K wrong) keeps the homography. Without K the focal
length is self-calibrated at keyframe switches (square pixels, principal point at the centre),
under the same check.

A frame that cannot be registered (blank, covered, unrelated, too fast) gives None; later frames
are tried against the last keyframe (KLT from the last good position, then ORB matching), so the
tracker recovers when the view comes back.
"""

from __future__ import annotations

import cv2
import numpy as np

from peer.config import TrackerConfig
from peer.geometry.homography import find_homography, normalize_homography, reprojection_errors

_DEFAULT = TrackerConfig()  # frozen, shared default
_EYE = np.eye(3)


def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation R (3, 3) minimising sum |b_i - R a_i|^2 for unit rays a, b (N, 3)."""
    U, _, Vt = np.linalg.svd(b.T @ a)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


class FrameTracker:
    """Tracks preview frames against a reference frame (the captured view).

    reference_frame: (H, W, 3) BGR or (H, W) grey uint8. K: optional (3, 3) intrinsics of the
    full-size frames; when given the motion is fitted as a pure rotation. update(frame) returns
    H (3, 3) (det 1) mapping reference pixels to the frame's pixels, or None when the frame is lost.
    """

    def __init__(
        self, reference_frame: np.ndarray, config: TrackerConfig = _DEFAULT, K: np.ndarray | None = None
    ) -> None:
        self.config = config
        ref = self._check(reference_frame)
        self.height, self.width = ref.shape[:2]
        s = min(1.0, config.work_width / self.width)
        self._work_size = (max(8, round(self.width * s)), max(8, round(self.height * s)))
        sx, sy = self._work_size[0] / self.width, self._work_size[1] / self.height
        # full px -> work px for resize(INTER_AREA): pixel centres map as (x + 0.5) s - 0.5
        self._S = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])
        self._S_inv = np.linalg.inv(self._S)
        if K is not None:
            K = np.asarray(K, float)
            if K.shape != (3, 3) or abs(np.linalg.det(K)) < 1e-12:
                raise ValueError("K must be an invertible (3, 3) intrinsics matrix")
            self._Kw = self._S @ K
            self._Kw_inv = np.linalg.inv(self._Kw)
        else:
            self._Kw = self._Kw_inv = None
        self._calibrate = K is None and config.self_calibrate
        self._focals: list[float] = []  # self-calibrated focal lengths, work px
        self._last_rms = 0.0  # rms residual of the last homography fit, work px
        self._win = (config.lk_window, config.lk_window)
        self._criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)
        self._orb = None
        self.frames = 0  # frames given to update
        self.keyframes = 0  # keyframe switches since the reference
        self.lost_frames = 0  # frames that gave None
        self.rotation_frames = 0  # frames fitted with the rotation model (K given and consistent)
        self.lost = False  # the last frame was lost
        self._H_vel = np.eye(3)  # motion of the last frame (previous -> last), work px
        self._start_keyframe(self._prepare(ref), np.eye(3))
        self.H: np.ndarray | None = np.eye(3)  # last H returned (reference -> last frame), full px

    # --- helpers ------------------------------------------------------------------------------

    def _check(self, frame: np.ndarray) -> np.ndarray:
        frame = np.asarray(frame)
        ok = frame.dtype == np.uint8 and (frame.ndim == 2 or (frame.ndim == 3 and frame.shape[2] in (3, 4)))
        if not ok or frame.shape[0] < 16 or frame.shape[1] < 16:
            raise ValueError(f"a frame must be (H, W) or (H, W, 3) uint8, at least 16 px, got "
                             f"{frame.shape} {frame.dtype}")
        if hasattr(self, "width") and frame.shape[:2] != (self.height, self.width) and not (
                frame.ndim == 2 and frame.shape == (self._work_size[1], self._work_size[0])):
            raise ValueError(f"frame size {frame.shape[1]}x{frame.shape[0]} differs from the reference "
                             f"{self.width}x{self.height}")
        return frame

    def _prepare(self, frame: np.ndarray) -> np.ndarray:
        grey = frame if frame.ndim == 2 else cv2.cvtColor(
            frame, cv2.COLOR_BGRA2GRAY if frame.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
        if (grey.shape[1], grey.shape[0]) != self._work_size:
            grey = cv2.resize(grey, self._work_size, interpolation=cv2.INTER_AREA)
        return grey

    def _key_for(self, grey: np.ndarray, init: np.ndarray) -> np.ndarray:
        """The keyframe with its grey gain and offset matched to this frame over their common content.

        KLT assumes constant brightness, but the captured photo and the preview (or auto-exposure
        steps) may differ a lot. The tracked corners' bounding boxes in the keyframe and at their
        guessed positions in this frame hold the same scene, so their mean and contrast give the
        gain and offset. Whole-frame statistics would not do: they change with the content as
        the view pans.
        """
        if not self.config.compensate_exposure or len(self._key_pts) < 8:
            return self._key_grey
        w, h = self._work_size

        def box(img: np.ndarray, pts: np.ndarray) -> tuple[float, float]:
            x0, y0 = np.clip(np.floor(pts.min(0)).astype(int), 0, [w - 1, h - 1])
            x1, y1 = np.clip(np.ceil(pts.max(0)).astype(int) + 1, 1, [w, h])
            m, sd = cv2.meanStdDev(img[y0:y1, x0:x1])
            return float(m[0, 0]), float(sd[0, 0])

        mk, sk = box(self._key_grey, self._key_pts)
        mc, sc = box(grey, init)
        gain = sc / max(sk, 1.0)
        if abs(gain - 1.0) < 0.04 and abs(mc - mk) < 4.0:
            return self._key_grey  # same exposure: keep the keyframe untouched
        return cv2.convertScaleAbs(self._key_grey, alpha=gain, beta=mc - gain * mk)

    def _detect(self, grey: np.ndarray) -> np.ndarray:
        c = self.config
        pts = cv2.goodFeaturesToTrack(grey, c.max_corners, c.corner_quality, c.corner_min_distance,
                                      blockSize=7)
        if pts is None:
            return np.zeros((0, 2), np.float32)
        return pts.reshape(-1, 2).astype(np.float32)

    def _start_keyframe(self, grey: np.ndarray, H_ref_key: np.ndarray) -> None:
        self._key_grey = grey
        self._H_ref_key = H_ref_key  # work px
        self._key_pts = self._detect(grey)  # (N, 2) work px in the keyframe
        self._cur_pts = self._key_pts.copy()  # their positions in the last good frame
        self._H_key_cur = np.eye(3)
        self._key_orb = None

    def _rotation_fit(self, Kw: np.ndarray, src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, float]:
        """(H = Kw R Kw^-1 with R fitted to the rays of src -> dst (N, 2) work px, its rms residual px)."""
        Kw_inv = np.linalg.inv(Kw)
        a = np.c_[src, np.ones(len(src))] @ Kw_inv.T
        b = np.c_[dst, np.ones(len(dst))] @ Kw_inv.T
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        H = normalize_homography(Kw @ _kabsch(a, b) @ Kw_inv)
        return H, float(np.sqrt(np.mean(reprojection_errors(H, src, dst) ** 2)))

    def _self_calibrate(self, src: np.ndarray, dst: np.ndarray, r_h: float) -> None:
        """Estimate the focal length from inlier matches src -> dst (work px) of a large enough turn.

        Assumes square pixels and the principal point at the image centre. The focal length
        minimising the rotation model's residuals is kept when that model fits about as well as
        the free homography; the median of the estimates so far becomes K (checked per frame).
        """
        c = self.config
        w, h = self._work_size
        cx, cy = (w - 1) / 2, (h - 1) / 2

        def cost(logf: float) -> float:
            f = np.exp(logf)
            return self._rotation_fit(np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]]), src, dst)[1]

        grid = np.linspace(np.log(0.3 * w), np.log(5.0 * w), 30)
        costs = [cost(g) for g in grid]
        i = int(np.argmin(costs))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
        g = (np.sqrt(5) - 1) / 2
        x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
        f1, f2 = cost(x1), cost(x2)
        for _ in range(30):  # golden section: |log f| to ~1e-7
            if f1 < f2:
                hi, x2, f2 = x2, x1, f1
                x1 = hi - g * (hi - lo)
                f1 = cost(x1)
            else:
                lo, x1, f1 = x1, x2, f2
                x2 = lo + g * (hi - lo)
                f2 = cost(x2)
        f = float(np.exp((lo + hi) / 2))
        Kw = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
        H_rot, r_rot = self._rotation_fit(Kw, src, dst)
        R = np.linalg.inv(Kw) @ H_rot @ Kw
        angle = np.degrees(np.arccos(np.clip((np.trace(R / np.cbrt(np.linalg.det(R))) - 1) / 2, -1, 1)))
        if angle < c.calibrate_min_deg or r_rot > r_h * (1.0 + c.rotation_slack):
            return
        self._focals.append(f)
        f = float(np.median(self._focals))
        self._Kw = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
        self._Kw_inv = np.linalg.inv(self._Kw)

    @property
    def focal_estimate(self) -> float | None:
        """Self-calibrated focal length in full-frame px (median of the estimates), None if none yet."""
        return float(np.median(self._focals)) / self._S[0, 0] if self._focals else None

    def _fit(self, src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        c = self.config
        fit = find_homography(src, dst, threshold=c.ransac_threshold)
        if fit is None:
            return None
        H, inl = fit
        if inl.sum() < c.min_inliers or inl.mean() < c.min_inlier_ratio:
            return None
        self._last_rms = float(np.sqrt(np.mean(reprojection_errors(H, src[inl], dst[inl]) ** 2)))
        if self._Kw is not None:  # rotation-only model on the inliers' rays
            H_rot, r_rot = self._rotation_fit(self._Kw, src[inl], dst[inl])
            # A wrong K (1% in f already drifts ~7 px over 60 deg) shows as residuals the free
            # homography does not have (exact K: rms ratio ~1.006; 1% off: ~1.19): keep the homography.
            if r_rot <= self._last_rms * (1.0 + c.rotation_slack):
                H = H_rot
                self.rotation_frames += 1
        return H, inl

    def _track(self, grey: np.ndarray, init: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """KLT of keyframe points pts into the frame grey from init; (positions, ok mask)."""
        c = self.config
        key = self._key_for(grey, init)
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(
            key, grey, pts, init.copy(), winSize=self._win, maxLevel=c.lk_levels,
            criteria=self._criteria, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        ok = st.ravel() == 1
        back, st2, _ = cv2.calcOpticalFlowPyrLK(
            grey, key, nxt, pts.copy(), winSize=self._win, maxLevel=c.lk_levels,
            criteria=self._criteria, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        ok &= st2.ravel() == 1
        ok &= np.linalg.norm(back - pts, axis=1) <= c.fb_max_error
        w, h = self._work_size
        ok &= (nxt[:, 0] >= 0) & (nxt[:, 0] <= w - 1) & (nxt[:, 1] >= 0) & (nxt[:, 1] <= h - 1)
        return nxt, ok

    def _orb_recover(self, grey: np.ndarray) -> np.ndarray | None:
        """H key -> frame from ORB matches (used only while lost)."""
        if self._orb is None:
            self._orb = cv2.ORB_create(1000)
        if self._key_orb is None:
            self._key_orb = self._orb.detectAndCompute(self._key_grey, None)
        kp1, d1 = self._key_orb
        kp2, d2 = self._orb.detectAndCompute(grey, None)
        if d1 is None or d2 is None or len(kp1) < 8 or len(kp2) < 8:
            return None
        matches = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(d1, d2, k=2)
        good = [m[0] for m in matches if len(m) == 2 and m[0].distance < 0.8 * m[1].distance]
        if len(good) < self.config.min_inliers:
            return None
        src = np.float32([kp1[m.queryIdx].pt for m in good])
        dst = np.float32([kp2[m.trainIdx].pt for m in good])
        fit = self._fit(src, dst)
        return None if fit is None else fit[0]

    def _full(self, H_work: np.ndarray) -> np.ndarray:
        return normalize_homography(self._S_inv @ H_work @ self._S)

    # --- API ----------------------------------------------------------------------------------

    @property
    def work_size(self) -> tuple[int, int]:
        """(width, height) px of the grey frames the tracker works on (TrackerConfig.work_width)."""
        return self._work_size

    def update(self, frame: np.ndarray, guess: np.ndarray | None = None) -> np.ndarray | None:
        """H (3, 3) mapping reference pixels to this frame's pixels (full size, det 1), or None if lost.

        frame: a full-size frame as the reference, or the same view already grey at ``work_size``
        ((h, w) uint8, downscaled as cv2.resize INTER_AREA or a JPEG decoded at a reduced scale
        would: pixel centres (x + 0.5) s - 0.5), which skips the conversion and the downscale.
        guess: an optional prediction of that H (3, 3), full px (e.g. from the phone's rotation
        sensor: K R K^-1); it is tried first as KLT's starting point (a fast turn then stays tracked),
        and only the image decides the H returned.
        """
        grey = self._prepare(self._check(frame))
        self.frames += 1
        c = self.config
        result = None
        guesses = []
        if len(self._key_pts) >= c.min_inliers:
            # initial guesses: the last frame's motion repeated (steady pans), then no motion
            if np.abs(self._H_vel - _EYE).max() > 1e-9:
                guesses.append(cv2.perspectiveTransform(
                    self._key_pts[None], self._H_vel @ self._H_key_cur)[0].astype(np.float32))
            guesses.append(self._cur_pts)
            if guess is not None:
                H_kc_guess = self._S @ np.asarray(guess, float) @ self._S_inv @ np.linalg.inv(self._H_ref_key)
                guesses.insert(0, cv2.perspectiveTransform(self._key_pts[None], H_kc_guess)[0].astype(np.float32))
        for init in guesses:
            nxt, ok = self._track(grey, init, self._key_pts)
            if ok.sum() >= c.min_inliers:
                fit = self._fit(self._key_pts[ok], nxt[ok])
                if fit is not None:
                    H_kc, inl = fit
                    result = (H_kc, np.flatnonzero(ok)[inl], nxt)
                    break
        if result is None:  # KLT failed (fast motion, occlusion, or still lost): match ORB
            H_kc = self._orb_recover(grey)
            if H_kc is not None:  # re-seed KLT from the ORB estimate
                init = cv2.perspectiveTransform(self._key_pts[None], H_kc)[0].astype(np.float32)
                nxt, ok = self._track(grey, init, self._key_pts)
                fit = self._fit(self._key_pts[ok], nxt[ok]) if ok.sum() >= c.min_inliers else None
                if fit is not None:
                    H_kc, inl = fit
                    result = (H_kc, np.flatnonzero(ok)[inl], nxt)
        if result is None:
            self.lost = True
            self.lost_frames += 1
            self.H = None
            self._H_vel = np.eye(3)
            return None
        H_kc, keep, nxt = result
        self._H_vel = normalize_homography(H_kc @ np.linalg.inv(self._H_key_cur))  # last frame -> this
        self.lost = False
        self._key_pts = self._key_pts[keep]
        self._cur_pts = nxt[keep].astype(np.float32)
        self._H_key_cur = H_kc
        H_ref_cur = normalize_homography(H_kc @ self._H_ref_key)
        # a new keyframe when the tracked corners thin out or bunch up at one side
        w, h = self._work_size
        span = self._cur_pts.max(0) - self._cur_pts.min(0) if len(self._cur_pts) else np.zeros(2)
        coverage = float(span[0] * span[1]) / (w * h)
        if len(self._cur_pts) < c.redetect_below or coverage < c.redetect_coverage:
            if self._calibrate:  # the turn since the keyframe is now at its largest
                self._self_calibrate(self._key_pts, self._cur_pts, self._last_rms)
            self._start_keyframe(grey, H_ref_cur)
            self.keyframes += 1
        self.H = self._full(H_ref_cur)
        return self.H

    @property
    def tracked_points(self) -> int:
        """Number of corners currently tracked from the keyframe."""
        return len(self._key_pts)
