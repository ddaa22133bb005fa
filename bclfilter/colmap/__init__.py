"""Structure from motion with COLMAP: bclfilter as the geometric verification step.

    from bclfilter.colmap import verify_database, reconstruct
    verify_database("project/database.db", min_inliers=15, resume=True, workers=2)
    reconstruct("photos/", "out/", camera_model="SIMPLE_RADIAL")

``pycolmap`` (``pip install "bclfilter[colmap]"``) is imported when a function runs, and
``ray`` (``pip install "bclfilter[ray]"``) only with ``workers > 0`` or a ``ray_address``;
a missing one raises ``MissingExtraError`` (an ``ImportError``) naming the install command.
Modules: ``verify`` (reading pairs, writing two-view geometries), ``worker`` (one batch),
``distributed`` (Ray), ``reconstruct`` (the pipeline), ``cli`` (``bclfilter colmap ...``).
"""

from bclfilter.colmap._deps import MissingExtraError
from bclfilter.colmap.reconstruct import reconstruct
from bclfilter.colmap.verify import ColmapVerificationWarning, read_pairs_file, verify_database

__all__ = ["ColmapVerificationWarning", "MissingExtraError", "read_pairs_file", "reconstruct",
           "verify_database"]
