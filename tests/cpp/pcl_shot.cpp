// PCL reference SHOT for the Rust tests (src/shot.rs).
//
// usage: pcl_shot IN OUT RADIUS
// IN:  u64 n, u64 m, then n rows of 6 f32 (x y z nx ny nz), then m rows of 3 f32 (queries).
//      m == 0: the descriptors of the n cloud points (the cloud is its own search surface);
//      else those of the m queries with the cloud as search surface.
// OUT: one row per described point of 9 + 352 f32: the LRF rows x, y, z, then SHOT352
//      (NaN where PCL cannot describe the point).
#include <pcl/features/shot.h>
#include <pcl/point_types.h>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <vector>

static bool read_all(std::FILE* f, void* dst, std::size_t bytes) {
  return std::fread(dst, 1, bytes, f) == bytes;
}

int main(int argc, char** argv) {
  if (argc != 4) {
    std::fprintf(stderr, "usage: %s IN OUT RADIUS\n", argv[0]);
    return 2;
  }
  std::FILE* in = std::fopen(argv[1], "rb");
  if (!in) {
    std::perror("open IN");
    return 1;
  }
  std::uint64_t n = 0, m = 0;
  if (!read_all(in, &n, 8) || !read_all(in, &m, 8)) {
    std::fprintf(stderr, "short header\n");
    return 1;
  }
  std::vector<float> cloud(n * 6), queries(m * 3);
  if (!read_all(in, cloud.data(), cloud.size() * 4) ||
      !read_all(in, queries.data(), queries.size() * 4)) {
    std::fprintf(stderr, "short body\n");
    return 1;
  }
  std::fclose(in);

  pcl::PointCloud<pcl::PointXYZ>::Ptr surface(new pcl::PointCloud<pcl::PointXYZ>);
  pcl::PointCloud<pcl::Normal>::Ptr normals(new pcl::PointCloud<pcl::Normal>);
  for (std::uint64_t i = 0; i < n; ++i) {
    const float* r = &cloud[i * 6];
    surface->push_back(pcl::PointXYZ(r[0], r[1], r[2]));
    normals->push_back(pcl::Normal(r[3], r[4], r[5]));
  }

  pcl::SHOTEstimation<pcl::PointXYZ, pcl::Normal, pcl::SHOT352> shot;
  shot.setRadiusSearch(std::atof(argv[3]));
  shot.setInputNormals(normals);
  if (m == 0) {
    shot.setInputCloud(surface);
  } else {
    pcl::PointCloud<pcl::PointXYZ>::Ptr input(new pcl::PointCloud<pcl::PointXYZ>);
    for (std::uint64_t i = 0; i < m; ++i) {
      const float* r = &queries[i * 3];
      input->push_back(pcl::PointXYZ(r[0], r[1], r[2]));
    }
    shot.setInputCloud(input);
    shot.setSearchSurface(surface);
  }
  pcl::PointCloud<pcl::SHOT352> out;
  shot.compute(out);

  std::FILE* o = std::fopen(argv[2], "wb");
  if (!o) {
    std::perror("open OUT");
    return 1;
  }
  for (const auto& d : out) {
    std::fwrite(d.rf, 4, 9, o);
    std::fwrite(d.descriptor, 4, 352, o);
  }
  std::fclose(o);
  return 0;
}
