"""The renderer's own OpenGL drawing: one shader, one framebuffer, one vertex array per chunk.

pyrender provides the off-screen context (EGL or OSMesa); drawing goes straight to OpenGL because
pyrender's per-draw Python work (uniform uploads, state changes) cost more than the rasterizing itself on
a CPU rasterizer. Vertex positions are in world coordinates, so a frame sets one uniform.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np
from OpenGL import GL

SHADER_DIR = Path(__file__).with_name("shaders")


def _compile(kind: int, src: str) -> int:
    sh = GL.glCreateShader(kind)
    GL.glShaderSource(sh, src)
    GL.glCompileShader(sh)
    if not GL.glGetShaderiv(sh, GL.GL_COMPILE_STATUS):
        raise RuntimeError(f"shader compile error: {GL.glGetShaderInfoLog(sh).decode()}")
    return sh


class BlockProgram:
    """The block shader program and its view-projection uniform."""

    def __init__(self) -> None:
        vs = _compile(GL.GL_VERTEX_SHADER, (SHADER_DIR / "block.vert").read_text())
        fs = _compile(GL.GL_FRAGMENT_SHADER, (SHADER_DIR / "block.frag").read_text())
        self.id = GL.glCreateProgram()
        GL.glAttachShader(self.id, vs)
        GL.glAttachShader(self.id, fs)
        GL.glLinkProgram(self.id)
        if not GL.glGetProgramiv(self.id, GL.GL_LINK_STATUS):
            raise RuntimeError(f"shader link error: {GL.glGetProgramInfoLog(self.id).decode()}")
        GL.glDeleteShader(vs)
        GL.glDeleteShader(fs)
        self.view_proj = GL.glGetUniformLocation(self.id, "view_proj")
        self.atlas = GL.glGetUniformLocation(self.id, "atlas")
        self.tile_size = GL.glGetUniformLocation(self.id, "tile_size")

    def delete(self) -> None:
        GL.glDeleteProgram(self.id)


def upload_atlas(rgba: np.ndarray, max_level: int = 4) -> int:
    """The texture atlas with nearest sampling and mip levels capped at 1 texel per tile, so tiles
    (and cut-out alpha) never mix."""
    tex = GL.glGenTextures(1)
    GL.glBindTexture(GL.GL_TEXTURE_2D, tex)
    h, w = rgba.shape[:2]
    # Uploaded bottom row first, so v = 1 is image row 0 (textures.tile_uv's convention).
    GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, GL.GL_RGBA8, w, h, 0, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE,
                    np.ascontiguousarray(rgba[::-1], dtype=np.uint8))
    GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MAG_FILTER, GL.GL_NEAREST)
    GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MIN_FILTER, GL.GL_NEAREST_MIPMAP_LINEAR)
    GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_WRAP_S, GL.GL_CLAMP_TO_EDGE)
    GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_WRAP_T, GL.GL_CLAMP_TO_EDGE)
    GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MAX_LEVEL, max_level)
    GL.glGenerateMipmap(GL.GL_TEXTURE_2D)
    GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
    return int(tex)


class Framebuffer:
    """An off-screen colour + depth target of ``size`` x ``size``, optionally multisampled (resolved on read)."""

    def __init__(self, size: int, samples: int = 0):
        self.size, self.samples = size, samples
        self._fbos: list[int] = []
        self._rbos: list[int] = []
        self.draw = self._make(samples)
        self.read = self._make(0) if samples else self.draw

    def _make(self, samples: int) -> int:
        fbo = int(GL.glGenFramebuffers(1))
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, fbo)
        for fmt, att in ((GL.GL_RGBA8, GL.GL_COLOR_ATTACHMENT0), (GL.GL_DEPTH_COMPONENT24, GL.GL_DEPTH_ATTACHMENT)):
            rb = int(GL.glGenRenderbuffers(1))
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, rb)
            if samples:
                GL.glRenderbufferStorageMultisample(GL.GL_RENDERBUFFER, samples, fmt, self.size, self.size)
            else:
                GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, fmt, self.size, self.size)
            GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, att, GL.GL_RENDERBUFFER, rb)
            self._rbos.append(rb)
        status = GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER)
        if status != GL.GL_FRAMEBUFFER_COMPLETE:
            raise RuntimeError(f"off-screen framebuffer incomplete (status {status:#x})")
        self._fbos.append(fbo)
        return fbo

    def read_pixels(self) -> tuple[np.ndarray, np.ndarray]:
        """(RGB uint8 (size, size, 3) with row 0 at the top, window depth float32 (size, size) in [0, 1])."""
        s = self.size
        if self.samples:
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self.draw)
            GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, self.read)
            GL.glBlitFramebuffer(0, 0, s, s, 0, 0, s, s, GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT, GL.GL_NEAREST)
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self.read)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        rgb = np.frombuffer(GL.glReadPixels(0, 0, s, s, GL.GL_RGB, GL.GL_UNSIGNED_BYTE), np.uint8).reshape(s, s, 3)
        dep = np.frombuffer(GL.glReadPixels(0, 0, s, s, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT), np.float32).reshape(s, s)
        return rgb[::-1], dep[::-1]

    def delete(self) -> None:
        GL.glDeleteFramebuffers(len(self._fbos), self._fbos)
        GL.glDeleteRenderbuffers(len(self._rbos), self._rbos)


class ChunkBuffer:
    """One chunk's geometry on the GPU: interleaved vertices, indices, and its draw ranges.

    ``groups`` are the opaque triangles by face direction (see :class:`worldgen.mesher.MeshData`);
    ``plants`` and ``water`` are (first triangle, count) ranges after them.
    """

    # position 3 x float32, tile origin 2 x uint16 (normalized), face coordinates 2 x uint8, 2 bytes of
    # padding, colour 4 x uint8 (normalized): 24 bytes.
    VERTEX = np.dtype([("pos", np.float32, 3), ("tile", np.uint16, 2), ("local", np.uint8, 2), ("pad", np.uint8, 2),
                       ("col", np.uint8, 4)])

    def __init__(self, positions: np.ndarray, tiles: np.ndarray, local: np.ndarray, colors: np.ndarray,
                 indices: np.ndarray, groups: list[tuple[int, int, float, float]], plants: tuple[int, int],
                 water: tuple[int, int], water_z: tuple[float, float] = (0.0, 0.0)):
        self.groups, self.plants, self.water = groups, plants, water
        self.water_z = water_z  # height range of the water surface
        self.n_triangles = int(indices.shape[0])
        data = np.zeros(positions.shape[0], dtype=self.VERTEX)
        data["pos"] = positions
        data["tile"] = np.clip(np.round(tiles * 65535.0), 0, 65535)
        data["local"] = np.round(local)
        data["col"] = np.clip(np.round(colors * 255.0), 0, 255)
        self.vao = int(GL.glGenVertexArrays(1))
        GL.glBindVertexArray(self.vao)
        self.vbo, self.ebo = (int(b) for b in GL.glGenBuffers(2))
        GL.glBindBuffer(GL.GL_ARRAY_BUFFER, self.vbo)
        GL.glBufferData(GL.GL_ARRAY_BUFFER, data.nbytes, data, GL.GL_STATIC_DRAW)
        stride = self.VERTEX.itemsize
        attrs = ((3, GL.GL_FLOAT, GL.GL_FALSE, 0), (2, GL.GL_UNSIGNED_SHORT, GL.GL_TRUE, 12),
                 (2, GL.GL_UNSIGNED_BYTE, GL.GL_FALSE, 16), (4, GL.GL_UNSIGNED_BYTE, GL.GL_TRUE, 20))
        for loc, (n, typ, norm, off) in enumerate(attrs):
            GL.glEnableVertexAttribArray(loc)
            GL.glVertexAttribPointer(loc, n, typ, norm, stride, ctypes.c_void_p(off))
        GL.glBindBuffer(GL.GL_ELEMENT_ARRAY_BUFFER, self.ebo)
        idx = np.ascontiguousarray(indices, dtype=np.uint32)
        GL.glBufferData(GL.GL_ELEMENT_ARRAY_BUFFER, idx.nbytes, idx, GL.GL_STATIC_DRAW)
        GL.glBindVertexArray(0)

    def draw_ranges(self, ranges: list[tuple[int, int]]) -> int:
        """Draw triangle ranges (first, count), merging adjacent ones; returns triangles drawn."""
        GL.glBindVertexArray(self.vao)
        n = 0
        start = count = 0
        for first, c in ranges + [(-1, 0)]:
            if count and first == start + count:
                count += c
                continue
            if count:
                GL.glDrawElements(GL.GL_TRIANGLES, 3 * count, GL.GL_UNSIGNED_INT, ctypes.c_void_p(12 * start))
                n += count
            start, count = first, c
        return n

    def delete(self) -> None:
        GL.glDeleteVertexArrays(1, [self.vao])
        GL.glDeleteBuffers(2, [self.vbo, self.ebo])
