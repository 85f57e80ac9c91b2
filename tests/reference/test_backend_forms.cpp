// The lifetime of a weight's prepared forms (PreparedForms, model/weights.hpp) and of the forms a backend keeps there
// (BackendForms, model/backend_forms.hpp), with a host allocator standing in for a device's, so that the contract the
// CUDA backend's weight cache rests on runs where there is no GPU:
//   a form is made once per weight and key, shared by every copy and part-view of the weight's view, dropped with its
//   last view; a new weight at the same address (placed into the same storage) never sees the old form;
//   a backend's form is released when its weight dies or when the backend closes, whichever comes first, exactly once,
//   and its bytes counted while it lives; a backend made later at the same address never finds the old forms.
#include <doctest/doctest.h>

#include <cstring>
#include <memory>
#include <new>
#include <set>
#include <stdexcept>
#include <string>
#include <vector>

#include "model/backend_forms.hpp"
#include "model/weights.hpp"

using namespace afg::ref;

namespace {

/// A host "device": allocations it made and has not released, and every release (a double release fails the test).
struct FakeDevice {
  std::set<void*> live;
  int allocations = 0, releases = 0;
  BackendForms::Allocate allocate() {
    return [this](std::size_t bytes) {
      void* p = ::operator new(bytes);
      live.insert(p);
      ++allocations;
      return p;
    };
  }
  BackendForms::Release release() {
    return [this](void* p) {
      CHECK_MESSAGE(live.erase(p) == 1, "released memory that is not allocated (twice, or never)");
      ++releases;
      ::operator delete(p);
    };
  }
};

/// The form "copy": the n floats of `host` copied into the backend's memory (what a device backend's weight upload is).
const float* copy_of(BackendForms& be, PreparedForms& forms, const float* host, std::size_t n) {
  return static_cast<const float*>(be.get(forms, "copy", n * sizeof(float),
                                          [&](void* m) { std::memcpy(m, host, n * sizeof(float)); }));
}

std::shared_ptr<const void> make_counted(int& made) {
  ++made;
  return std::make_shared<int>(made);
}

}  // namespace

TEST_CASE("prepared forms: made once per weight and key, shared by copies and part-views, dropped with the weight") {
  std::vector<float> w(12, 1.0f), b(4, 0.5f);
  int made = 0;
  std::weak_ptr<const void> form;
  {
    LinearW lw{w.data(), b.data(), 4, 3};
    REQUIRE(lw.prepared != nullptr);
    const auto f = lw.prepared->get("k", [&] { return make_counted(made); });
    form = f;
    CHECK(made == 1);
    CHECK(lw.prepared->get("k", [&] { return make_counted(made); }) == f);  // again: the same form
    const LinearW copy = lw;
    CHECK(copy.prepared->get("k", [&] { return make_counted(made); }) == f);  // a copy shares it
    CHECK(lw.rows(1, 2).prepared->get("k", [&] { return make_counted(made); }) == f);  // so does a part of it
    CHECK(made == 1);
    CHECK(lw.prepared->get("other", [&] { return make_counted(made); }) != f);  // another key: another form
    CHECK(made == 2);
    CHECK(lw.prepared->size() == 2);
    const LinearW fresh{w.data(), b.data(), 4, 3};  // another view of the same arrays: a weight of its own
    CHECK(fresh.prepared != lw.prepared);
    ConvW c{w.data(), b.data(), 4, 3, 1, 1};
    CHECK(c.as_linear().prepared == c.prepared);
    CHECK(NormW{b.data(), b.data(), 4}.prepared != nullptr);
  }
  CHECK(form.expired());  // the last view gone: the form with it
}

TEST_CASE("prepared forms: a new weight at the same address never sees the old weight's form") {
  alignas(LinearW) unsigned char storage[sizeof(LinearW)];
  std::vector<float> w(6, 1.0f), b(2, 0.0f);
  int made = 0;
  auto* first = new (storage) LinearW{w.data(), b.data(), 2, 3};
  const auto old_form = first->prepared->get("k", [&] { return make_counted(made); });
  first->~LinearW();
  std::fill(w.begin(), w.end(), 2.0f);  // the storage reused with other values
  auto* second = new (storage) LinearW{w.data(), b.data(), 2, 3};  // the same view address, the same data address
  REQUIRE(static_cast<void*>(second) == static_cast<void*>(first));
  const auto new_form = second->prepared->get("k", [&] { return make_counted(made); });
  CHECK(made == 2);  // made again
  CHECK(new_form != old_form);
  second->~LinearW();
}

TEST_CASE("backend forms: the weight dies first, the form's memory is released then, once") {
  FakeDevice dev;
  std::vector<float> host{1, 2, 3, 4, 5, 6};
  {
    BackendForms be(dev.allocate(), dev.release());
    {
      LinearW lw{host.data(), host.data(), 2, 3};
      const float* d = copy_of(be, *lw.prepared, host.data(), host.size());
      CHECK(std::vector<float>(d, d + host.size()) == host);
      CHECK(copy_of(be, *lw.prepared, host.data(), host.size()) == d);  // made once
      const LinearW copy = lw;
      CHECK(copy_of(be, *copy.prepared, host.data(), host.size()) == d);
      CHECK(dev.allocations == 1);
      CHECK(be.count() == 1);
      CHECK(be.bytes() == host.size() * sizeof(float));
    }
    CHECK(dev.releases == 1);  // the weight gone: its form with it
    CHECK(dev.live.empty());
    CHECK(be.count() == 0);
    CHECK(be.bytes() == 0);
  }
  CHECK(dev.releases == 1);  // the backend's end releases nothing twice
}

TEST_CASE("backend forms: the backend dies first, its forms are released then, the weight's end releases nothing") {
  FakeDevice dev;
  std::vector<float> host(100, 3.0f);
  LinearW a{host.data(), host.data(), 10, 10}, b{host.data() + 50, host.data(), 5, 10};
  {
    BackendForms be(dev.allocate(), dev.release());
    copy_of(be, *a.prepared, host.data(), 100);
    copy_of(be, *b.prepared, host.data() + 50, 50);
    CHECK(be.bytes() == 150 * sizeof(float));
    be.close();
    CHECK(dev.releases == 2);
    CHECK(be.bytes() == 0);
    CHECK_THROWS_AS(copy_of(be, *a.prepared, host.data(), 100), std::logic_error);  // a husk is never memory
  }
  CHECK(dev.live.empty());
  CHECK(a.prepared->size() == 1);  // the husk stays with the weight, and goes with it
  a = LinearW{};
  b = LinearW{};
  CHECK(dev.releases == 2);
}

TEST_CASE("backend forms: a backend at the same address as a closed one makes its own forms") {
  FakeDevice dev;
  std::vector<float> host(8, 1.0f);
  const LinearW lw{host.data(), host.data(), 2, 4};
  alignas(BackendForms) unsigned char storage[sizeof(BackendForms)];
  auto* first = new (storage) BackendForms(dev.allocate(), dev.release());
  copy_of(*first, *lw.prepared, host.data(), host.size());
  first->~BackendForms();
  CHECK(dev.releases == 1);
  auto* second = new (storage) BackendForms(dev.allocate(), dev.release());
  REQUIRE(static_cast<void*>(second) == static_cast<void*>(first));
  const float* d = copy_of(*second, *lw.prepared, host.data(), host.size());  // not the first one's husk
  CHECK(d != nullptr);
  CHECK(dev.allocations == 2);
  CHECK(lw.prepared->size() == 2);  // the husk and the new form
  second->~BackendForms();
  CHECK(dev.live.empty());
}

TEST_CASE("backend forms: a weight freed and reallocated at the same address gets a fresh copy") {
  FakeDevice dev;
  BackendForms be(dev.allocate(), dev.release());
  std::vector<float> storage(64);
  for (std::size_t i = 0; i < storage.size(); ++i) storage[i] = float(i);
  alignas(LinearW) unsigned char view[sizeof(LinearW)];
  auto* w = new (view) LinearW{storage.data(), storage.data(), 8, 8};
  CHECK(copy_of(be, *w->prepared, storage.data(), 64)[10] == 10.0f);
  w->~LinearW();  // the weight freed ...
  CHECK(dev.releases == 1);
  storage[10] = -1.0f;  // ... its storage refilled: equal to the old values everywhere but one
  w = new (view) LinearW{storage.data(), storage.data(), 8, 8};  // ... and a new weight at the same addresses
  CHECK(copy_of(be, *w->prepared, storage.data(), 64)[10] == -1.0f);
  w->~LinearW();
}

TEST_CASE("backend forms: a fill that throws leaves no form and no memory") {
  FakeDevice dev;
  BackendForms be(dev.allocate(), dev.release());
  const NormW n{nullptr, nullptr, 4};
  CHECK_THROWS_AS(be.get(*n.prepared, "x", 16, [](void*) { throw std::runtime_error("upload failed"); }),
                  std::runtime_error);
  CHECK(n.prepared->size() == 0);
  CHECK(be.count() == 0);
  CHECK(dev.live.empty());
  CHECK(dev.releases == 1);
}
