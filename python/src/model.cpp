// python/src/model.cpp — afg.Model and afg.Session: the reference CUT3R port (reference/model/session.hpp) on numpy
// images. Session.step(image) preprocesses an H x W x 3 uint8 image as `afg run` does (reference/eval/image.hpp:
// resize + centre crop to the model size, (x/255 − 0.5)/0.5) and returns the frame's outputs as numpy arrays (copies:
// the session reuses its buffers). The GIL is released while a frame runs; sessions over one Model may step in
// parallel threads (one session is stepped by one thread at a time; a second caller waits).
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <cstring>
#include <mutex>

#include "array.hpp"
#include "bindings.hpp"
#include "eval/image.hpp"
#include "model/session.hpp"

namespace afg::python {

namespace {

struct PyModel {
  std::shared_ptr<const ref::Model> model;
};

py::array_t<float> to_array(const float* data, std::vector<py::ssize_t> shape) {
  py::array_t<float> a(shape);
  std::memcpy(a.mutable_data(), data, static_cast<std::size_t>(a.size()) * sizeof(float));
  return a;
}
py::array_t<float> to_array(const std::vector<float>& v, std::vector<py::ssize_t> shape) {
  py::ssize_t n = 1;
  for (auto s : shape) n *= s;
  if (v.size() != static_cast<std::size_t>(n)) return py::array_t<float>(std::vector<py::ssize_t>{0});
  return to_array(v.data(), std::move(shape));
}

class PySession {
 public:
  PySession(PyModel model, py::handle rule, int size, int reset_interval, bool reset_overlap)
      : model_(model.model), size_(size == 0 ? model.model->config().preferred_long_side() : size) {
    if (size < 0) throw py::value_error("afg: Session: expected a positive size (0: the model's own), got " + std::to_string(size));
    if (reset_interval < 0)
      throw py::value_error("afg: Session: expected reset_interval >= 0, got " + std::to_string(reset_interval));
    ref::SessionOptions so;
    so.reset_interval = reset_interval;
    so.reset_overlap = reset_overlap;
    session_ = std::make_unique<ref::Session>(model_, rule_f32(rule), so);
  }

  /// An H x W x 3 uint8 image (numpy, or anything numpy converts: a torch CPU tensor), preprocessed like `afg run`.
  py::dict step(py::handle obj, bool update) {
    const py::array image = py::array::ensure(obj);
    if (!image) throw py::type_error("afg: Session.step: image: expected an H x W x 3 uint8 array");
    auto shape = [&] { return "shape " + std::string(py::str(image.attr("shape"))); };  // only for a message
    if (image.ndim() != 3 || image.shape(2) != 3) throw ShapeError("Session.step: image", "an H x W x 3 RGB array", shape());
    if (image.shape(0) < 1 || image.shape(1) < 1 ||
        static_cast<std::size_t>(image.shape(0)) * static_cast<std::size_t>(image.shape(1)) > eval::kMaxImagePixels)
      throw ShapeError("Session.step: image",
                       "an image of 1 to " + std::to_string(eval::kMaxImagePixels) + " pixels (as the loaders accept)", shape());
    if (image.dtype().kind() != 'u' || image.itemsize() != 1)
      throw py::type_error("afg: Session.step: image: expected uint8 RGB, got dtype " + std::string(py::str(image.dtype())) +
                           " (use step_normalized for a preprocessed float32 [3, H, W] frame)");
    const auto px = py::array_t<std::uint8_t, py::array::c_style>::ensure(image);
    eval::Image img(static_cast<int>(image.shape(1)), static_cast<int>(image.shape(0)));
    std::memcpy(img.rgb.data(), px.data(), img.rgb.size());
    eval::Preprocessed prep;
    {
      py::gil_scoped_release nogil;
      eval::PreprocessOptions po;
      po.size = size_;
      prep = eval::preprocess(img, po);
    }
    py::dict d = run(prep.chw.data(), prep.plan.height, prep.plan.width, update);
    py::array_t<std::uint8_t> crop({prep.image.height, prep.image.width, 3});
    std::memcpy(crop.mutable_data(), prep.image.rgb.data(), prep.image.rgb.size());
    d["image"] = crop;
    return d;
  }

  /// A preprocessed float32 [3, H, W] frame (as the golden inputs hold them), used without a copy.
  py::dict step_normalized(py::handle chw, bool update) {
    Borrowed b(chw, "Session.step_normalized: image", Access::read);
    b.require<float>(3);
    if (b.extent(0) != 3)
      throw ShapeError("Session.step_normalized: image", "[3, H, W]", "first extent " + std::to_string(b.extent(0)));
    return run(static_cast<const float*>(b.data()), static_cast<int>(b.extent(1)), static_cast<int>(b.extent(2)), update);
  }

  void reset() {
    py::gil_scoped_release nogil;
    std::lock_guard<std::mutex> lock(mu_);
    session_->reset();
  }

  py::array_t<float> state() {
    std::unique_lock<std::mutex> lock = locked();
    const ref::ModelConfig& c = model_->config();
    return to_array(session_->state(), {c.state_size, c.dec_embed_dim});
  }
  std::string rule() const { return session_->rule().spec(); }

  /// The state's view of a camera (ref::Session::query): camera_to_world 4x4 (the first frame's camera coordinates),
  /// intrinsics 3x3 in pixels of height x width (default: the last frame's size). Writes nothing.
  py::dict query(py::handle pose, py::handle intrinsics, int height, int width) {
    ref::QueryCamera cam;
    auto read = [](py::handle obj, const char* what, py::ssize_t rows, py::ssize_t cols, float* dst) {
      const auto a = py::array_t<float, py::array::c_style | py::array::forcecast>::ensure(obj);
      if (!a || a.ndim() != 2 || a.shape(0) != rows || a.shape(1) != cols)
        throw ShapeError(std::string("Session.query: ") + what,
                         "a " + std::to_string(rows) + " x " + std::to_string(cols) + " array of numbers",
                         a ? "shape " + std::string(py::str(py::array(a).attr("shape"))) : std::string("not an array"));
      std::memcpy(dst, a.data(), sizeof(float) * rows * cols);
    };
    read(pose, "camera_to_world", 4, 4, cam.camera_to_world.data());
    read(intrinsics, "intrinsics", 3, 3, cam.intrinsics.data());
    std::unique_lock<std::mutex> lock = locked();
    cam.height = height > 0 ? height : session_->last().height;
    cam.width = width > 0 ? width : session_->last().width;
    if (cam.height <= 0 || cam.width <= 0)
      throw py::value_error("afg: Session.query: expected height and width (no frame has set a size yet)");
    ref::QueryResult q;
    {
      py::gil_scoped_release nogil;
      q = session_->query(cam);
    }
    return outputs(q.out, q.height, q.width, q.camera_to_world);
  }

 private:
  std::unique_lock<std::mutex> locked() {
    py::gil_scoped_release nogil;
    return std::unique_lock<std::mutex>(mu_);
  }

  py::dict run(const float* chw, int h, int w, bool update) {
    ref::FrameInput in;
    in.image = chw;
    in.height = h;
    in.width = w;
    in.update = update;
    std::unique_lock<std::mutex> lock;
    const ref::FrameResult* r = nullptr;
    {
      py::gil_scoped_release nogil;
      lock = std::unique_lock<std::mutex>(mu_);
      r = &session_->step(in);
    }
    const py::ssize_t N = model_->config().state_size;
    py::dict d = outputs(r->out, r->height, r->width, r->camera_to_world);
    d["beta"] = to_array(r->beta, {N});
    d["gate"] = to_array(r->gate, {N});
    d["alpha"] = double(r->alpha);
    d["report"] = r->report;
    d["frame"] = r->frame;
    d["chunk"] = r->chunk;
    d["bypass"] = r->bypass;
    return d;
  }

  // The per-pixel outputs and the pose of a frame or a query.
  static py::dict outputs(const ref::HeadOutputs& o, py::ssize_t H, py::ssize_t W, const std::array<float, 16>& c2w) {
    py::dict d;
    d["points"] = to_array(o.pts3d_self, {H, W, 3});
    d["confidence"] = to_array(o.conf_self, {H, W});
    // In the frame of the chunk's first camera (the world until the first reset; camera_to_world chains on).
    d["points_chunk"] = to_array(o.pts3d_other, {H, W, 3});
    d["confidence_chunk"] = to_array(o.conf, {H, W});
    py::array_t<float> depth({H, W});
    if (o.pts3d_self.size() == static_cast<std::size_t>(H * W * 3))
      for (py::ssize_t i = 0; i < H * W; ++i) depth.mutable_data()[i] = o.pts3d_self[static_cast<std::size_t>(3 * i + 2)];
    d["depth"] = depth;
    d["rgb"] = to_array(o.rgb, {H, W, 3});
    d["camera_pose"] = to_array(o.camera_pose, {7});
    d["camera_to_world"] = to_array(c2w.data(), {4, 4});
    return d;
  }

  std::shared_ptr<const ref::Model> model_;
  int size_;
  std::unique_ptr<ref::Session> session_;
  std::mutex mu_;
};

}  // namespace

void bind_model(py::module_& m) {
  m.def("load_image", [](const std::string& path) {
        eval::Image img;
        {
          py::gil_scoped_release nogil;
          img = eval::load_image(path);
        }
        py::array_t<std::uint8_t> a({img.height, img.width, 3});
        std::memcpy(a.mutable_data(), img.rgb.data(), img.rgb.size());
        return a;
      }, py::arg("path"), "An 8-bit RGB image (PNG, JPEG, BMP) as an H x W x 3 uint8 array.");
  m.def("write_png", [](const std::string& path, const py::array& image) {
        if (image.ndim() != 3 || image.shape(2) != 3 || image.dtype().kind() != 'u' || image.itemsize() != 1)
          throw py::type_error("afg: write_png: expected an H x W x 3 uint8 array");
        const auto px = py::array_t<std::uint8_t, py::array::c_style>::ensure(image);
        eval::Image img(static_cast<int>(image.shape(1)), static_cast<int>(image.shape(0)));
        std::memcpy(img.rgb.data(), px.data(), img.rgb.size());
        py::gil_scoped_release nogil;
        eval::write_png(path, img);
      }, py::arg("path"), py::arg("image"), "Writes an H x W x 3 uint8 array as a PNG.");
  m.def("list_images", &eval::list_images, py::arg("folder"),
        "The .png/.jpg/.jpeg/.bmp files of a folder in natural order, as `afg run` reads a folder.");

  py::class_<PyModel>(m, "Model", "A reference CUT3R model, immutable and shared by any number of Sessions.")
      .def_static("load", [](const std::string& folder, const std::string& device) {
             py::gil_scoped_release nogil;
             return PyModel{ref::Model::load(folder, ref::backend_named(device))};
           }, py::arg("folder"), py::kw_only(), py::arg("device") = "cpu",
           "A model folder: config.json + weights.safetensors; device as `afg run --device` (cpu, cpu-bf16, cuda, ...).")
      .def_static("random", [](const std::string& preset, std::uint64_t seed, const std::string& device) {
             py::gil_scoped_release nogil;
             return PyModel{ref::Model::random(preset, seed, ref::backend_named(device))};
           }, py::arg("preset"), py::arg("seed") = 0, py::kw_only(), py::arg("device") = "cpu",
           "A preset (tiny, tiny-dpt, cut3r-224, cut3r-512), seeded random weights; device as in load.")
      .def_property_readonly("device", [](const PyModel& p) { return std::string(p.model->network().backend().name()); })
      .def_property_readonly("name", [](const PyModel& p) { return p.model->config().name; })
      .def_property_readonly("state_tokens", [](const PyModel& p) { return p.model->config().state_size; })
      .def_property_readonly("state_dim", [](const PyModel& p) { return p.model->config().dec_embed_dim; })
      .def_property_readonly("patch_size", [](const PyModel& p) { return p.model->config().patch_size; })
      .def_property_readonly("initial_state", [](const PyModel& p) {
        const auto& c = p.model->config();
        return to_array(p.model->initial_state(), {c.state_size, c.dec_embed_dim});
      });

  py::class_<PySession>(m, "Session", "One stream over a Model: Session(model, rule='cut3r', size=0, reset_interval=0); size 0: the "
                   "long side the model folder was built for, else 512.")
      .def(py::init<PyModel, py::handle, int, int, bool>(), py::arg("model"), py::arg("rule") = "cut3r",
           py::arg("size") = 0, py::arg("reset_interval") = 0, py::arg("reset_overlap") = true)
      .def("step", &PySession::step, py::arg("image"), py::kw_only(), py::arg("update") = true,
           "One H x W x 3 uint8 frame (preprocessed as `afg run`); a dict of numpy arrays and the FrameReport.")
      .def("step_normalized", &PySession::step_normalized, py::arg("image"), py::kw_only(), py::arg("update") = true,
           "One preprocessed float32 [3, H, W] frame with values (x/255 - 0.5)/0.5.")
      .def("query", &PySession::query, py::arg("camera_to_world"), py::arg("intrinsics"), py::kw_only(),
           py::arg("height") = 0, py::arg("width") = 0,
           "The state's view of a camera (CUT3R's ray-map query): camera_to_world 4x4 in the first frame's camera "
           "coordinates, intrinsics 3x3 in pixels of height x width (0: the last frame's size). The same dict as step's "
           "outputs (points, depth, points_chunk, confidence, rgb, camera_pose, camera_to_world); S, the memory and "
           "the rule are not written.")
      .def("reset", &PySession::reset, "The next frame starts a new chunk (state, memory and rule back to their initial values).")
      .def_property_readonly("state", &PySession::state, "S [N, D] (a copy)")
      .def_property_readonly("rule", &PySession::rule);
}

}  // namespace afg::python
