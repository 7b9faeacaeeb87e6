"""``memix stream convert <dataset> --help`` texts: the layout each converter expects, with an
example tree. Plain strings (no imports), so building the command line stays cheap."""

from __future__ import annotations

LAYOUTS = {
    "tum": """\
TUM RGB-D (and Bonn RGB-D Dynamic, same layout). SRC is one sequence folder:

  rgbd_dataset_freiburg3_walking_xyz/
    rgb.txt            # "timestamp rgb/<timestamp>.png" after '#' comment lines
    depth.txt          # "timestamp depth/<timestamp>.png"
    groundtruth.txt    # "timestamp tx ty tz qx qy qz qw" (colour camera -> world)
    rgb/1305031102.175304.png ...
    depth/1305031102.160407.png ...   # 16-bit, 5000 = 1 m, 0 = missing

Exact timestamps; depth and ground truth are associated to each image by the reader (20 ms).
Intrinsics come from the folder name (freiburg1/2/3, rgbd_bonn); any other name gets none
(a warning) unless --intrinsics is given.""",
    "7scenes": """\
Microsoft 7-Scenes. SRC is one sequence (OUT an .mcap) or a whole scene folder (OUT a
directory that receives one seq-XX.mcap per sequence; --sequence 1,3 or --split test picks):

  chess/
    TrainSplit.txt  TestSplit.txt     # lines "sequence1", ... -> seq-01
    seq-01/
      frame-000000.color.png          # 640x480 RGB
      frame-000000.depth.proj.png     # optional: depth in the colour camera (mm, 0 invalid)
      frame-000000.depth.png          # raw depth camera (mm, 65535 invalid), not registered
      frame-000000.pose.txt           # 4x4 camera -> world
    seq-02/ ...

Frames carry the colour K (f 525, c 320 240); with raw depth only, the depth camera's K
(f 585) is in the metadata and the depth is marked unregistered. Frame NNNNNN is at
NNNNNN / fps seconds (--fps, 30).""",
    "kitti": """\
KITTI. SRC is one of:

  raw drive (--camera image_02 | image_03; --depth DIR for the annotated depth tree):
    2011_09_26/
      calib_cam_to_cam.txt            # P_rect_02 / P_rect_03 -> K
      2011_09_26_drive_0002_sync/     # <- SRC
        image_02/timestamps.txt  image_02/data/0000000000.png ...
        proj_depth/groundtruth/image_02/0000000005.png ...   # or --depth
  odometry (SRC = dataset/sequences/NN, or dataset with --sequence NN):
    dataset/
      sequences/00/{image_2, image_3}/000000.png  calib.txt (P2, P3)  times.txt
      poses/00.txt                    # 3x4 per line: left camera (cam0) -> world (cam0 at
                                      # frame 0); stored for the chosen colour camera
  depth selection (SRC = one of its folders; --sequence picks the drive):
    depth_selection/val_selection_cropped/
      image/2011_09_26_drive_0002_sync_image_0000000005_image_02.png
      groundtruth_depth/2011_09_26_drive_0002_sync_groundtruth_depth_0000000005_image_02.png
      intrinsics/2011_09_26_drive_0002_sync_image_0000000005_image_02.txt   # 3x3 K
    depth_selection/test_depth_prediction_anonymous/{image, intrinsics}/0000000000.*
  gathered (MonST3R prepare_kitti.py; --sequence picks the drive):
    val_selection_cropped/image_gathered/<drive>_02/*.png
    val_selection_cropped/groundtruth_depth_gathered/<drive>_02/*.png

Depth PNGs: uint16, value / 256 m, 0 invalid (an 8-bit save is refused).""",
    "scannet": """\
ScanNet v2. SRC is one scene in one of these layouts:

  python SensReader export:
    scene0000_00/
      color/0.jpg 10.jpg ...          # file name = frame number (frame_skip leaves gaps)
      depth/0.png ...                 # uint16 mm, 0 invalid (depth camera, 640x480)
      pose/0.txt ...                  # 4x4 camera -> world (-inf rows: left out)
      intrinsic/intrinsic_color.txt intrinsic_depth.txt   # 4x4
      scene0000_00.txt or _info.txt   # optional: sensor sizes K was made for
  C++ SensReader output:
    scene0000_00/_info.txt frame-000000.color.jpg frame-000000.depth.pgm frame-000000.pose.txt
  eval subset (CUT3R/TTT3R; --subset N, default 90):
    scene0000_00/color_90/frame_0000.jpg  depth_90/frame_0000.png  pose_90.txt

Frame n is at n / fps seconds (--fps, 30). Frames carry the colour K, rescaled to the stored
colour size if the export resized the images; the depth camera's K is in the metadata.""",
    "images": """\
A folder of PNG/JPEG images (natural sort order, all of one size), one frame each at --fps:

  my_walk/
    img1.png img2.png ... img10.png

No depth or poses; intrinsics only with --intrinsics fx,fy,cx,cy.""",
}
"""Per dataset: the ``--help`` description (layout, example tree, conventions)."""

SHORT = {
    "tum": "a TUM RGB-D or Bonn sequence folder",
    "7scenes": "a 7-Scenes seq-XX folder, or a scene folder (one stream per sequence)",
    "kitti": "a KITTI raw drive, odometry sequence, depth-selection or gathered folder",
    "scannet": "a ScanNet scene (python or C++ SensReader export, or eval subset)",
    "images": "a folder of PNG/JPEG images",
}
"""Per dataset: the one-line help in ``memix stream convert --help``."""
