"""Before / after: replace cv2.findEssentialMat with bclfilter.find_essential_bcl.

The only change to an OpenCV script is the function name; the arguments and the return types
stay the same. Runs offline on the leuven pair bundled with bclfilter (OpenCV sample data).

    python examples/replace_find_essential.py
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
pts1 = np.float32([kp1[m.queryIdx].pt for m in matches])
pts2 = np.float32([kp2[m.trainIdx].pt for m in matches])
print(f"{len(matches)} SIFT nearest-neighbour matches")


def report(name, E, mask):
    n_good, R, t, _ = cv2.recoverPose(E, pts1, pts2, cameraMatrix=K, mask=mask.copy())
    print(f"\n{name}")
    print(f"  E: {type(E).__name__} {E.dtype} {E.shape}\n{np.array2string(E, precision=4)}")
    print(f"  mask: {type(mask).__name__} {mask.dtype} {mask.shape}, "
          f"inliers {int(mask.sum())} / {len(mask)}")
    print(f"  recoverPose: {n_good} points in front of both cameras, "
          f"t = {np.array2string(t.ravel(), precision=3)}")


# before: OpenCV
E, mask = cv2.findEssentialMat(pts1, pts2, K, cv2.USAC_MAGSAC, 0.999, 1.0, 10000)
report("before: cv2.findEssentialMat(pts1, pts2, K, cv2.USAC_MAGSAC, 0.999, 1.0, 10000)",
       E[:3], mask)

# after: BCLNet in front of the same estimator
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    E, mask = bclfilter.find_essential_bcl(pts1, pts2, K, cv2.USAC_MAGSAC, 0.999, 1.0, 10000)
report("after: bclfilter.find_essential_bcl(pts1, pts2, K, cv2.USAC_MAGSAC, 0.999, 1.0, 10000)",
       E, mask)
for w in caught:
    print(f"  NOTE: {w.message}")
