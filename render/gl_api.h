// The GL functions the backend calls, as a table filled from one context's proc_address.
// Calling through the table (never through linked gl* symbols) keeps OSMesa and GLFW/GLX
// builds from silently binding to another library's no-op entry points.
#pragma once

#include <GL/glcorearb.h>

#include "render/gl_context.h"

namespace dice::render {

#define DICE_GL_FUNCTIONS(X)                                             \
  X(PFNGLGETSTRINGPROC, GetString)                                       \
  X(PFNGLGETINTEGERVPROC, GetIntegerv)                                   \
  X(PFNGLGETERRORPROC, GetError)                                         \
  X(PFNGLVIEWPORTPROC, Viewport)                                         \
  X(PFNGLSCISSORPROC, Scissor)                                           \
  X(PFNGLENABLEPROC, Enable)                                             \
  X(PFNGLDISABLEPROC, Disable)                                           \
  X(PFNGLBLENDFUNCSEPARATEPROC, BlendFuncSeparate)                       \
  X(PFNGLCLEARCOLORPROC, ClearColor)                                     \
  X(PFNGLCLEARPROC, Clear)                                               \
  X(PFNGLFINISHPROC, Finish)                                             \
  X(PFNGLGENFRAMEBUFFERSPROC, GenFramebuffers)                           \
  X(PFNGLDELETEFRAMEBUFFERSPROC, DeleteFramebuffers)                     \
  X(PFNGLBINDFRAMEBUFFERPROC, BindFramebuffer)                           \
  X(PFNGLFRAMEBUFFERRENDERBUFFERPROC, FramebufferRenderbuffer)           \
  X(PFNGLCHECKFRAMEBUFFERSTATUSPROC, CheckFramebufferStatus)             \
  X(PFNGLGENRENDERBUFFERSPROC, GenRenderbuffers)                         \
  X(PFNGLDELETERENDERBUFFERSPROC, DeleteRenderbuffers)                   \
  X(PFNGLBINDRENDERBUFFERPROC, BindRenderbuffer)                         \
  X(PFNGLRENDERBUFFERSTORAGEPROC, RenderbufferStorage)                   \
  X(PFNGLRENDERBUFFERSTORAGEMULTISAMPLEPROC, RenderbufferStorageMultisample) \
  X(PFNGLBLITFRAMEBUFFERPROC, BlitFramebuffer)                           \
  X(PFNGLREADPIXELSPROC, ReadPixels)                                     \
  X(PFNGLPIXELSTOREIPROC, PixelStorei)                                   \
  X(PFNGLCREATESHADERPROC, CreateShader)                                 \
  X(PFNGLDELETESHADERPROC, DeleteShader)                                 \
  X(PFNGLSHADERSOURCEPROC, ShaderSource)                                 \
  X(PFNGLCOMPILESHADERPROC, CompileShader)                               \
  X(PFNGLGETSHADERIVPROC, GetShaderiv)                                   \
  X(PFNGLGETSHADERINFOLOGPROC, GetShaderInfoLog)                         \
  X(PFNGLCREATEPROGRAMPROC, CreateProgram)                               \
  X(PFNGLDELETEPROGRAMPROC, DeleteProgram)                               \
  X(PFNGLATTACHSHADERPROC, AttachShader)                                 \
  X(PFNGLBINDATTRIBLOCATIONPROC, BindAttribLocation)                     \
  X(PFNGLLINKPROGRAMPROC, LinkProgram)                                   \
  X(PFNGLGETPROGRAMIVPROC, GetProgramiv)                                 \
  X(PFNGLGETPROGRAMINFOLOGPROC, GetProgramInfoLog)                       \
  X(PFNGLUSEPROGRAMPROC, UseProgram)                                     \
  X(PFNGLGETUNIFORMLOCATIONPROC, GetUniformLocation)                     \
  X(PFNGLUNIFORM2FPROC, Uniform2f)                                       \
  X(PFNGLUNIFORM1IPROC, Uniform1i)                                       \
  X(PFNGLGENVERTEXARRAYSPROC, GenVertexArrays)                           \
  X(PFNGLDELETEVERTEXARRAYSPROC, DeleteVertexArrays)                     \
  X(PFNGLBINDVERTEXARRAYPROC, BindVertexArray)                           \
  X(PFNGLGENBUFFERSPROC, GenBuffers)                                     \
  X(PFNGLDELETEBUFFERSPROC, DeleteBuffers)                               \
  X(PFNGLBINDBUFFERPROC, BindBuffer)                                     \
  X(PFNGLBUFFERDATAPROC, BufferData)                                     \
  X(PFNGLVERTEXATTRIBPOINTERPROC, VertexAttribPointer)                   \
  X(PFNGLENABLEVERTEXATTRIBARRAYPROC, EnableVertexAttribArray)           \
  X(PFNGLDRAWARRAYSPROC, DrawArrays)                                     \
  X(PFNGLGENTEXTURESPROC, GenTextures)                                   \
  X(PFNGLDELETETEXTURESPROC, DeleteTextures)                             \
  X(PFNGLBINDTEXTUREPROC, BindTexture)                                   \
  X(PFNGLACTIVETEXTUREPROC, ActiveTexture)                               \
  X(PFNGLTEXIMAGE2DPROC, TexImage2D)                                     \
  X(PFNGLTEXPARAMETERIPROC, TexParameteri)

struct GlApi {
#define DICE_GL_DECLARE(type, name) type name = nullptr;
  DICE_GL_FUNCTIONS(DICE_GL_DECLARE)
#undef DICE_GL_DECLARE

  // Throws dice::Error naming the first function the context does not provide.
  static GlApi load(const GlContext& context);
};

}  // namespace dice::render
