// The one thing drawing code needs from a window system: a current GL 3.3+ core context and a
// way to look up its functions. Headless output uses OSMesa; the viewer will add GLFW. Drawing
// code never learns which (GL symbols resolved by the linker may belong to the wrong library,
// so every GL call goes through a table loaded from proc_address; see render/gl_api.h).
#pragma once

#include <memory>
#include <string>

namespace dice::render {

class GlContext {
 public:
  virtual ~GlContext() = default;
  virtual void make_current() = 0;
  virtual void* proc_address(const char* name) const = 0;
  virtual std::string name() const = 0;  // "OSMesa", "GLFW"
  virtual std::string vendor() const = 0;
  virtual std::string renderer() const = 0;
  virtual std::string version() const = 0;
};

// A 3.3 core context without a display. Throws dice::Error naming what was found (vendor,
// renderer, version) when no such context can be made.
std::unique_ptr<GlContext> create_osmesa_context();

// Parses "4.5 (Core Profile) Mesa 22.3.6" → 4, 5; false when it does not start with a version.
bool parse_gl_version(const std::string& version, int& major, int& minor);

}  // namespace dice::render
