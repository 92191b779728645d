"""The demo project: the ICT-FaceKit face on a believable 18-actuator animatronic head (`build_demo_bundle`,
the `facecloning demo build` entry point), and the data setting / downloader for the face."""

from .build import build_demo_bundle
from .data import download_ict_face, ict_face_dir, shared_data_dir

__all__ = ["build_demo_bundle", "download_ict_face", "ict_face_dir", "shared_data_dir"]
