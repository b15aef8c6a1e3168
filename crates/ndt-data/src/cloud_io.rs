//! Point cloud readers: PointNetVLAD `.bin`, KITTI `.bin`, PCD, PLY, LAS, `.npy`.
