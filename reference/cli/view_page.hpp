// The HTML/JavaScript template of view.html (run_view.hpp): /*AFG_THREE_JS*/ becomes three.js, /*AFG_DATA*/ the
// run's JSON. The page exposes its state as window.afgView (frame, setFrame, highlight, ...) for tests.
#pragma once

#include <string_view>

namespace afg::cli {

std::string_view view_page_template();

}  // namespace afg::cli
