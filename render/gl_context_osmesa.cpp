// GL/osmesa.h drags in GL/gl.h, which clashes with GL/glcorearb.h: it stays in this file only.
#include <GL/osmesa.h>

#include <cstdio>
#include <vector>

#include "core/base/common.h"
#include "render/gl_context.h"

namespace dice::render {

bool parse_gl_version(const std::string& v, int& major, int& minor) {
  return std::sscanf(v.c_str(), "%d.%d", &major, &minor) == 2;
}

namespace {

using GetStringFn = const GLubyte* (*)(GLenum);

class OsmesaContext final : public GlContext {
 public:
  OsmesaContext() {
    const int attribs[] = {OSMESA_FORMAT,        OSMESA_RGBA,
                           OSMESA_DEPTH_BITS,    0,
                           OSMESA_STENCIL_BITS,  0,
                           OSMESA_ACCUM_BITS,    0,
                           OSMESA_PROFILE,       OSMESA_CORE_PROFILE,
                           OSMESA_CONTEXT_MAJOR_VERSION, 3,
                           OSMESA_CONTEXT_MINOR_VERSION, 3,
                           0};
    context_ = OSMesaCreateContextAttribs(attribs, nullptr);
    if (!context_) {
      // Say what this Mesa can do at all, from a legacy context, to make the failure actionable.
      const std::string found = probe_legacy();
      fail("OSMesa could not create an OpenGL 3.3 core context (" + found +
           "); the renderer needs Mesa with OSMesa and GL 3.3 (Debian: libosmesa6)");
    }
    make_current();
    auto get_string = reinterpret_cast<GetStringFn>(proc_address("glGetString"));
    if (!get_string) fail("OSMesa: glGetString is missing from libOSMesa");
    auto str = [&](GLenum e) {
      const GLubyte* s = get_string(e);
      return s ? std::string(reinterpret_cast<const char*>(s)) : std::string("?");
    };
    vendor_ = str(GL_VENDOR);
    renderer_ = str(GL_RENDERER);
    version_ = str(GL_VERSION);
    int major = 0, minor = 0;
    if (!parse_gl_version(version_, major, minor) || major * 10 + minor < 33)
      fail("OSMesa gave OpenGL '" + version_ + "' (" + vendor_ + ", " + renderer_ +
           "); the renderer needs 3.3 core or newer");
  }
  ~OsmesaContext() override {
    if (context_) OSMesaDestroyContext(context_);
  }
  void make_current() override {
    // Drawing goes to our own framebuffer objects; OSMesa only needs some buffer to bind.
    if (!OSMesaMakeCurrent(context_, buffer_.data(), GL_UNSIGNED_BYTE, kSide, kSide))
      fail("OSMesa: could not make the context current");
  }
  void* proc_address(const char* name) const override {
    return reinterpret_cast<void*>(OSMesaGetProcAddress(name));
  }
  std::string name() const override { return "OSMesa"; }
  std::string vendor() const override { return vendor_; }
  std::string renderer() const override { return renderer_; }
  std::string version() const override { return version_; }

 private:
  static std::string probe_legacy() {
    OSMesaContext legacy = OSMesaCreateContextExt(OSMESA_RGBA, 0, 0, 0, nullptr);
    if (!legacy) return "no OSMesa context of any kind";
    std::vector<unsigned char> buffer(kSide * kSide * 4);
    std::string out = "found no context at all";
    if (OSMesaMakeCurrent(legacy, buffer.data(), GL_UNSIGNED_BYTE, kSide, kSide)) {
      auto get_string = reinterpret_cast<GetStringFn>(OSMesaGetProcAddress("glGetString"));
      auto str = [&](GLenum e) {
        const GLubyte* s = get_string ? get_string(e) : nullptr;
        return s ? std::string(reinterpret_cast<const char*>(s)) : std::string("?");
      };
      out = "found '" + str(GL_VERSION) + "' from " + str(GL_VENDOR) + ", " + str(GL_RENDERER);
    }
    OSMesaDestroyContext(legacy);
    return out;
  }

  static constexpr int kSide = 4;
  ::OSMesaContext context_ = nullptr;
  std::vector<unsigned char> buffer_ = std::vector<unsigned char>(kSide * kSide * 4);
  std::string vendor_, renderer_, version_;
};

}  // namespace

std::unique_ptr<GlContext> create_osmesa_context() { return std::make_unique<OsmesaContext>(); }

}  // namespace dice::render
