// The TTF goes into .rodata with the assembler's .incbin: no generated source, no runtime path.
// DICE_FONT_FILE is set by render/CMakeLists.txt, which also makes this object depend on it.
#ifndef DICE_FONT_FILE
#error "DICE_FONT_FILE must name the bundled TTF"
#endif

asm(".pushsection .rodata\n"
    ".balign 16\n"
    ".globl dice_render_font_ttf\n"
    "dice_render_font_ttf:\n"
    ".incbin \"" DICE_FONT_FILE "\"\n"
    ".globl dice_render_font_ttf_end\n"
    "dice_render_font_ttf_end:\n"
    ".byte 0\n"
    ".popsection\n");
