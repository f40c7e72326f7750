#define GLFW_INCLUDE_NONE
#include "app/view/gl_context_glfw.h"

#include <GL/glcorearb.h>
#include <GLFW/glfw3.h>

#include "core/base/common.h"

namespace dice::view {
namespace {

std::string last_glfw_error() {
  const char* description = nullptr;
  glfwGetError(&description);
  return description ? description : "no reason given";
}

}  // namespace

GLFWwindow* create_window(int width, int height, const std::string& title) {
  if (!glfwInit())
    fail("GLFW could not start (" + last_glfw_error() +
         "); dice-view needs an X display (DISPLAY), e.g. xvfb-run for headless use");
  glfwWindowHint(GLFW_CONTEXT_VERSION_MAJOR, 3);
  glfwWindowHint(GLFW_CONTEXT_VERSION_MINOR, 3);
  glfwWindowHint(GLFW_OPENGL_PROFILE, GLFW_OPENGL_CORE_PROFILE);
  glfwWindowHint(GLFW_OPENGL_FORWARD_COMPAT, GLFW_TRUE);
  // Anti-aliasing comes from our own MSAA framebuffer, which screenshots read as well.
  glfwWindowHint(GLFW_SAMPLES, 0);
  GLFWwindow* window = glfwCreateWindow(width, height, title.c_str(), nullptr, nullptr);
  if (!window) {
    const std::string why = last_glfw_error();
    glfwTerminate();
    fail("GLFW could not open an OpenGL 3.3 core window (" + why + ")");
  }
  return window;
}

GlfwContext::GlfwContext(GLFWwindow* window) : window_(window) {
  make_current();
  auto get_string = reinterpret_cast<PFNGLGETSTRINGPROC>(proc_address("glGetString"));
  if (!get_string) fail("GLFW: the context has no glGetString");
  auto str = [&](GLenum e) {
    const GLubyte* s = get_string(e);
    return s ? std::string(reinterpret_cast<const char*>(s)) : std::string("?");
  };
  vendor_ = str(GL_VENDOR);
  renderer_ = str(GL_RENDERER);
  version_ = str(GL_VERSION);
}

void GlfwContext::make_current() { glfwMakeContextCurrent(window_); }

void* GlfwContext::proc_address(const char* name) const {
  return reinterpret_cast<void*>(glfwGetProcAddress(name));
}

}  // namespace dice::view
