// render::GlContext for a GLFW window, so the viewer draws with the same backend as
// `dice render` (which uses OSMesa) and the drawing code never learns which context it has.
#pragma once

#include <memory>
#include <string>

#include "render/gl_context.h"

struct GLFWwindow;

namespace dice::view {

class GlfwContext final : public render::GlContext {
 public:
  // Takes the window's context; the window must outlive this object.
  explicit GlfwContext(GLFWwindow* window);
  void make_current() override;
  void* proc_address(const char* name) const override;
  std::string name() const override { return "GLFW"; }
  std::string vendor() const override { return vendor_; }
  std::string renderer() const override { return renderer_; }
  std::string version() const override { return version_; }

 private:
  GLFWwindow* window_;
  std::string vendor_, renderer_, version_;
};

// A window with a 3.3 core context. Throws dice::Error with GLFW's own words when there is no
// display or no such context.
GLFWwindow* create_window(int width, int height, const std::string& title);

}  // namespace dice::view
