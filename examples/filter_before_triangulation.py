"""Filter SIFT matches with BCLNet, then recover the pose and triangulate.

filter_matches takes and returns OpenCV's own types (cv2.KeyPoint lists, cv2.DMatch lists),
so it slots in between the matcher and cv2.recoverPose / cv2.triangulatePoints.

    python examples/filter_before_triangulation.py
"""

import warnings
from pathlib import Path

import cv2
import numpy as np
import torch

import bclfilter

torch.set_num_threads(1)
leuven = Path(bclfilter.__file__).parent / "assets" / "leuven"
img1 = cv2.imread(str(leuven / "leuvenA.jpg"), cv2.IMREAD_GRAYSCALE)
img2 = cv2.imread(str(leuven / "leuvenB.jpg"), cv2.IMREAD_GRAYSCALE)
K = np.loadtxt(leuven / "K.txt")

sift = cv2.SIFT_create(nfeatures=2000, contrastThreshold=1e-5)
kp1, des1 = sift.detectAndCompute(img1, None)
kp2, des2 = sift.detectAndCompute(img2, None)
matches = cv2.BFMatcher(cv2.NORM_L2).match(des1, des2)

with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    good, info = bclfilter.filter_matches(kp1, kp2, matches, K, K, threshold=1.0,
                                          maxIters=10000, return_info=True)
print(f"filter_matches: {len(good)} of {len(matches)} matches kept "
      f"({type(good).__name__} of {type(good[0]).__name__}); backend {info['backend']}")
if info["fallback"]:
    print(f"  fallback: {info['fallback']}")

pts1 = np.float64([kp1[m.queryIdx].pt for m in good])
pts2 = np.float64([kp2[m.trainIdx].pt for m in good])
n_front, R, t, pose_mask = cv2.recoverPose(info["E"], pts1, pts2, cameraMatrix=K)
front = pose_mask.ravel() > 0
print(f"recoverPose: {n_front} of {len(good)} kept matches pass the cheirality check")

P1 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
P2 = K @ np.hstack([R, t])
X = cv2.triangulatePoints(P1, P2, pts1[front].T, pts2[front].T)
X = (X[:3] / X[3]).T  # (n, 3), camera-1 frame, baseline = 1


def reproject(P, X):
    x = (P @ np.hstack([X, np.ones((len(X), 1))]).T).T
    return x[:, :2] / x[:, 2:]


e1 = np.linalg.norm(reproject(P1, X) - pts1[front], axis=1)
e2 = np.linalg.norm(reproject(P2, X) - pts2[front], axis=1)
depth2 = (X @ R.T + t.ravel())[:, 2]
in_front = (X[:, 2] > 0) & (depth2 > 0)
print(f"triangulated {len(X)} points, {int(in_front.sum())} in front of both cameras")
print(f"reprojection error (px): image 1 mean {e1.mean():.3f} / median {np.median(e1):.3f}, "
      f"image 2 mean {e2.mean():.3f} / median {np.median(e2):.3f}")
for w in caught:
    print(f"NOTE: {w.message}")
