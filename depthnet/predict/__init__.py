"""``depthnet predict``: depth maps, colourised images, 16-bit PNGs and PLY point clouds of image
and video files (`images`), and the point-cloud maths and writer (`pointcloud`)."""
