// Every primitive the draw list has, on one page: the golden image the GL backend is tested
// against, and the picture of what figures can use (screenshots/gallery.png).
#pragma once

#include "render/draw_list.h"

namespace dice::render {

DrawList gallery_draw_list();  // 640 × 480 logical pixels

}  // namespace dice::render
