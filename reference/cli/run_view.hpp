// view.html of a run folder: one self-contained page (no server, no external URL) showing what `afg run` wrote.
//
// Reads from the run folder (stream_runner.hpp names each file):
//   summary.json     rule, model, input, image_size; its "points" key says the run wrote points.ply
//   trajectory.txt   camera-to-world poses (TUM), one per frame
//   gates.csv        α_t, β̄_t, std β_t per frame (as many rows as poses)
//   focal.txt        focal length per frame (the frusta: principal point at the image centre)
//   points.ply       the world points, with their confidence when the file carries it (required when summary.json
//                    has "points"; absent runs, --no-ply, get a page without a cloud)
//   groundtruth.txt  optional: the ground truth, drawn Sim(3)-aligned onto the estimate (Umeyama on the centres of
//                    the frames with equal timestamps)
// The cloud on the page is at most max_points points, evenly spaced over the file's order (decimate below); the page
// says how many of how many it shows. three.js (three.min.js and examples/js/controls/OrbitControls.js under
// three_js_dir, Debian's libjs-three) is read when the page is written and inlined into it.
// Numeric arrays travel as base64 little-endian float32 / uint8 inside one JSON block of the page.
#pragma once

#include <cstddef>
#include <string>
#include <vector>

#include "afg/config.hpp"

namespace afg::cli {

class ViewError : public afg::Error {
 public:
  using afg::Error::Error;
};

struct ViewOptions {
  std::size_t max_points = 300000;                        // the cloud on the page holds at most this many (0: all)
  std::string three_js_dir = "/usr/share/javascript/three";  // Debian's libjs-three
};

// The indices of an even decimation of n items to at most cap (cap 0: all): i_k = floor(k·n / m), k = 0..m-1,
// m = min(n, cap); increasing, first index 0, gaps floor(n/m) or ceil(n/m).
std::vector<std::size_t> decimate(std::size_t n, std::size_t cap);

// The page of run_dir as text. Throws ViewError naming the missing or malformed file.
std::string run_view_html(const std::string& run_dir, const ViewOptions& options = {});

// Writes run_dir/view.html (run_view_html) and returns its path. Throws ViewError.
std::string write_run_view(const std::string& run_dir, const ViewOptions& options = {});

}  // namespace afg::cli
