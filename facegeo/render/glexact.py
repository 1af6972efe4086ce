"""The exact backward map on GL with the per-pixel doubt flagged by the shaders: :func:`gl_exact_backward_map`.

:func:`facegeo.flow.backward_map` (``method="gl"``, exact visibility, the default on GL) used to
rasterize the destination on GL and re-decide its pixels near edges on the CPU over the whole
raster (:func:`facegeo.render.raster.rasterize`), draw the source ids in a second id pass, and
classify every destination pixel in numpy (:func:`facegeo.flow.maps.visible_exact`). Here four GL
draws (positions from vertex buffers, per-triangle data fetched from buffer textures: one RGBA
texel per vertex and per triangle) leave only the doubtful pixels to the CPU. Each draws inside a
scissor box (:func:`_box`: the bounding box of the drawn triangles' corners, grown by
:data:`BOX_PAD`), the source's for pass 1 and the destination's for the others, so clears, reads
and the CPU's arrays are the box's (a mouth drawn from a mesh subset costs its own box, not the
frame); llvmpipe's cost is mostly per triangle, which is why no pass carries data per triangle
that it does not need:

1. *source ids*: the source mesh, ``gl_PrimitiveID`` into an R32I texture (kept on the GPU).
2. *destination*: the indexed destination mesh carrying the source position ``(x, y)``
   (``noperspective``): per pixel the map (RG32F), the triangle id (R32I) and the depth (R32F).
   *Code* (one triangle over the box at the far plane, drawn where pass 2's depth is nearer, i.e.
   on the covered pixels): from each pixel's id and map, a code byte: bit 0 "valid for sure", bit 1
   "the exact visibility test must decide", bit 2 "the pixel centre lies within
   :data:`~facegeo.render.raster.EDGE_TOLERANCE` (+ :data:`FLAG_SLACK`) of an edge line of its own
   triangle" (GL's snapping may have put it in the wrong one). Bits 0 and 1 are
   :func:`~facegeo.flow.maps.visible_exact`'s rule: the source ids at the four pixel centres
   around the source point are the point's own triangle, or triangles that share a vertex with it
   and have its orientation in the source view (bit 0 where the triangle is also not flipped
   between the views; orientations come from the CPU in float64). Evaluated once per pixel rather
   than per fragment of every drawn triangle.
3. *near triangles*: every triangle drawn grown by the edge tolerance (scaled about its incentre,
   or for slivers a right triangle holding its grown bounding box); a pixel is flagged where a
   triangle ``T`` other than the one GL chose there (``g``) comes within the tolerance of its
   centre and is not clearly behind ``g`` (``T``'s plane at the centre in float32 against GL's
   depth of ``g``, with the slack :data:`DEPTH_SLACK` + :data:`SLOPE_SLACK` x slopes), or where any
   triangle comes that close to a background pixel. ``g``'s edge neighbours of ``g``'s
   orientation are skipped: they lie across the common edge, so they cover no centre that bit 2
   leaves unflagged. Before it, one draw over the box writes the id code of ``g`` into the pass's
   depth buffer and the triangles are drawn at their own codes with the depth test ``NOTEQUAL``:
   llvmpipe drops the fragments of ``T == g`` (the shader's first discard) before the shader runs.

Why bit 2 and pass 3 find every pixel whose GL triangle ``g`` can differ from the exact rule's ``e``
(:func:`~facegeo.render.raster.front_triangles`: covering by the top-left rule, nearest, then the
smaller index), given that GL's coverage is wrong only within its snapping (< ``EDGE_TOLERANCE``)
of an edge: if GL covered the centre with ``g`` wrongly, the centre is near ``g``'s edge (bit 2);
if GL missed ``e``, the centre is near ``e``'s edge and ``e`` is not behind ``g`` (pass 3); if both
cover it and GL ordered them wrongly, their depths there differ by less than the slack (pass 3).
These flags replace the heuristics of :func:`~facegeo.render.raster._refine_edges` (background
pixels next to the face, neighbours on triangles without a common vertex, folds near the rim).
``tests/test_glexact.py`` checks that every pixel where GL's id differs from the reference's is
flagged, and that the final ids are the reference's everywhere.

The CPU then re-decides the flagged pixels: those flagged by bit 2 alone among ``g`` and its edge
neighbours by the reference's exact inside test and depth (:func:`_near_edge_owner`; on corpus
faces nearly all of them), the rest by :func:`~facegeo.render.raster.front_triangles` over the
triangles whose bounding boxes can hold them (:func:`_boxes_holding`); evaluates the map in float64
where the triangle changed or the exact visibility test must run, and runs
:func:`~facegeo.render.raster.visible_points` on those points only (over the triangles whose
boxes can hold them). The GL
objects (buffers, textures, framebuffers, programs) are made once per context and size and reused.
"""

from __future__ import annotations

import ctypes
from contextlib import contextmanager

import numpy as np

from ..errors import BackendError
from ..imageops.warp import OUTSIDE
from .gl import _VERTEX, current_context, exact_raster_state, program
from .glmap import _unflipped_transform
from .raster import EDGE_TOLERANCE, _front_triangles, _visible_points

__all__ = ["gl_exact_backward_map", "gl_flags", "map_points", "edge_neighbours", "FLAG_SLACK", "DEPTH_SLACK",
           "SLOPE_SLACK"]

FLAG_SLACK = 2e-3
"""px: added to :data:`EDGE_TOLERANCE` in the shaders' distance tests (float32 evaluation from
float32 vertices moves a distance by ~1e-4 px at 1024 px); the flags stay a superset."""

DEPTH_SLACK = 0.01
"""px: a triangle counts as "not clearly behind" the chosen one ``g`` when its plane at the pixel
centre is within this plus ``SLOPE_SLACK x (|grad z| of it + the largest of g and g's edge
neighbours)`` of g's depth there."""

SLOPE_SLACK = 0.03
"""px per unit depth slope: covers GL's depth error at the centre (``EDGE_TOLERANCE x |grad z|``) and
how far an edge neighbour's plane departs from ``g``'s within ``EDGE_TOLERANCE`` of their common
edge (``2 x (EDGE_TOLERANCE + FLAG_SLACK) x`` the larger slope)."""

GROW_SLACK = 0.02
"""px: pass 3 draws each triangle grown by its reach plus this (GL snaps the grown corners too)."""

_passes: dict = {}                  # (backend, width, height) -> _ExactPass
_last_destination: dict = {}        # the last destination's key, GL ids and re-decided pixels (replaced whole)

_HEAD = """#version 330 core
uniform usamplerBuffer tri_buf;    // per triangle: its 3 vertex indices and source orientation + 1
                                   // (bits 0-1) | not flipped between the views (bit 2)
uniform samplerBuffer dst_buf;     // per destination vertex: x, y, depth px (and padding)
float cross2(vec2 a, vec2 b) { return a.x * b.y - a.y * b.x; }
bool shares(uvec3 a, uvec3 b) { return any(equal(a.xxx, b)) || any(equal(a.yyy, b)) || any(equal(a.zzz, b)); }
"""

_ID_VERTEX = _VERTEX                 # the id pass's vertex shader (facegeo.render.gl)
_ID_FRAGMENT = """#version 330 core
layout(location = 0) out int id;
void main() { id = gl_PrimitiveID; }
"""
# pass 2 draws the indexed mesh (glDrawElements: each vertex shaded once): the destination position
# and the source position as vertex attributes; the fragments write only what the depth test keeps
# (no flat data per triangle, so GL's triangle setup stays cheap; the code pass does the rest)
_MAP_VERTEX = """#version 330 core
layout(location = 0) in vec3 position;
layout(location = 1) in vec3 source;
uniform vec3 scale;
uniform vec3 offset;
noperspective out vec2 src;
noperspective out float depth;
void main() {
    src = source.xy;
    depth = position.z;
    gl_Position = vec4(position * scale + offset, 1.0);
}
"""
_MAP_FRAGMENT = """#version 330 core
noperspective in vec2 src;
noperspective in float depth;
layout(location = 0) out vec2 map;
layout(location = 1) out int id;
layout(location = 2) out float zinfo;  // depth px
void main() {
    map = src;
    id = gl_PrimitiveID;
    zinfo = depth;
}
"""
# the code pass: one triangle over the scissor box at the far plane, drawn where pass 2's depth is
# nearer (the covered pixels; the others keep code 0); per pixel centre, from pass 2's id and map
_CODE_VERTEX = """#version 330 core
void main() { gl_Position = vec4(gl_VertexID == 1 ? 3.0 : -1.0, gl_VertexID == 2 ? 3.0 : -1.0, 1.0, 1.0); }
"""
_CODE_FRAGMENT = _HEAD + """
uniform isampler2D dst_ids;
uniform sampler2D dst_map;
uniform isampler2D source_ids;
uniform vec2 size;
uniform float reach;               // px: EDGE_TOLERANCE + slack
layout(location = 0) out uint code;
// a source pixel centre's triangle c leaves the point on t's visible sheet: t itself, or a triangle
// sharing a vertex with t and of t's orientation in the source view
bool same_sheet(int c, int t, uvec3 ft, uint info) {
    if (c == t) return true;
    if (c < 0) return false;
    uvec4 tc = texelFetch(tri_buf, c);
    return (tc.w & 3u) == (info & 3u) && shares(tc.xyz, ft);
}
void main() {
    ivec2 pix = ivec2(gl_FragCoord.xy);
    int t = texelFetch(dst_ids, pix, 0).r;
    if (t < 0) {
        code = 0u;
        return;
    }
    uvec4 tt = texelFetch(tri_buf, t);
    uvec3 ft = tt.xyz;
    uint info = tt.w;
    vec2 a = texelFetch(dst_buf, int(ft.x)).xy;
    vec2 e1 = texelFetch(dst_buf, int(ft.y)).xy - a, e2 = texelFetch(dst_buf, int(ft.z)).xy - a;
    // bit 2: the pixel centre near an edge of its own triangle (min |w_k| x smallest altitude)
    float area = cross2(e1, e2);
    float altitude = abs(area) / max(max(max(length(e1), length(e2)), length(e2 - e1)), 1e-30);
    vec2 q = gl_FragCoord.xy - 0.5 - a;
    float w1 = cross2(q, e2) / area, w2 = cross2(e1, q) / area;
    bool near = !(altitude >= reach) || min(min(abs(w1), abs(w2)), abs(1.0 - w1 - w2)) * altitude < reach;
    // bits 0, 1: visible_exact's rule at the four source pixel centres around the point
    vec2 s = texelFetch(dst_map, pix, 0).xy;
    bool inside = s.x > -0.5 && s.x < size.x - 0.5 && s.y > -0.5 && s.y < size.y - 0.5;
    bool inner = s.x >= 0.0 && s.x <= size.x - 1.0 && s.y >= 0.0 && s.y <= size.y - 1.0
        && size.x >= 2.0 && size.y >= 2.0;
    bool sure = inner;
    if (inner) {
        ivec2 b0 = min(ivec2(floor(s)), ivec2(size) - 2);
        ivec4 c = ivec4(texelFetch(source_ids, b0, 0).r, texelFetch(source_ids, b0 + ivec2(1, 0), 0).r,
                        texelFetch(source_ids, b0 + ivec2(0, 1), 0).r, texelFetch(source_ids, b0 + ivec2(1, 1), 0).r);
        if (!all(equal(c, ivec4(t)))) {
            sure = same_sheet(c.x, t, ft, info) && same_sheet(c.y, t, ft, info) && same_sheet(c.z, t, ft, info)
                && same_sheet(c.w, t, ft, info);
        }
    }
    bool unflipped = (info & 4u) != 0u;
    code = ((sure && unflipped) ? 1u : 0u) | ((inside && !sure && unflipped) ? 2u : 0u) | (near ? 4u : 0u);
}
"""
# pass 3 draws 3 vertices per triangle (glDrawArrays): the triangle grown by `grow` px (scaled
# about its incentre: each edge moves out by `grow`), or for slivers (the scale would explode) a
# right triangle holding its bounding box grown by `grow`; the fragments fetch the triangle's
# corners only when its id is not the one GL chose there (most are, and are discarded first)
_EDGE_VERTEX = _HEAD + """
uniform vec3 scale;
uniform vec3 offset;
uniform float grow;
flat out int tri;
void main() {
    int t = gl_VertexID / 3;
    int k = gl_VertexID - 3 * t;
    uvec3 f = texelFetch(tri_buf, t).xyz;
    vec2 pa = texelFetch(dst_buf, int(f.x)).xy, pb = texelFetch(dst_buf, int(f.y)).xy;
    vec2 pc = texelFetch(dst_buf, int(f.z)).xy;
    tri = t;
    float la = length(pb - pc), lb = length(pc - pa), lc = length(pa - pb);
    float perimeter = la + lb + lc;
    float inradius = abs(cross2(pb - pa, pc - pa)) / max(perimeter, 1e-30);
    vec2 corner;
    if (inradius > 0.1 * grow) {
        vec2 centre = (pa * la + pb * lb + pc * lc) / perimeter;
        vec2 v = k == 0 ? pa : (k == 1 ? pb : pc);
        corner = centre + (inradius + grow) / inradius * (v - centre);
    } else {
        // legs 2.5 x the box's sides: the hypotenuse passes beyond the box's far corner
        vec2 lo = min(min(pa, pb), pc) - grow;
        vec2 side = 2.5 * (max(max(pa, pb), pc) + grow - lo);
        corner = lo + (k == 1 ? vec2(side.x, 0.0) : (k == 2 ? vec2(0.0, side.y) : vec2(0.0)));
    }
    // depth: the triangle's id code (see _ID_DEPTH_FRAGMENT): the depth test NOTEQUAL skips the
    // fragments on the pixels GL gave this very triangle before the fragment shader runs
    gl_Position = vec4(corner * scale.xy + offset.xy, float(t + 1) * (2.0 / 65536.0) - 1.0, 1.0);
}
"""
# before pass 3: the id code of pass 2's triangle at every pixel of the box into pass 3's depth buffer
# ((id + 1) / 65536; 0 on the background): pass 3 draws triangle t at depth (t + 1) / 65536 with the
# depth test NOTEQUAL, so llvmpipe skips its fragments where g == t (which the shader discards first
# anyway) before running the shader. The codes lie 2^-16 apart, far beyond any rounding of the
# depth, so a rounding can only let through a fragment that the shader then discards itself.
_ID_DEPTH_FRAGMENT = """#version 330 core
uniform isampler2D dst_ids;
void main() {
    int g = texelFetch(dst_ids, ivec2(gl_FragCoord.xy), 0).r;
    gl_FragDepth = g < 0 ? 0.0 : float(g + 1) / 65536.0;
}
"""
ID_DEPTH_LIMIT = 65535 - 1
"""Meshes of up to this many triangles get pass 3's depth-coded skipping (the codes need 16 bits)."""
_EDGE_FRAGMENT = """#version 330 core
flat in int tri;
uniform isampler2D dst_ids;
uniform sampler2D dst_z;           // pass 2's depth px
uniform usamplerBuffer tri_buf;
uniform samplerBuffer dst_buf;
uniform samplerBuffer adj_buf;     // per triangle: its edge neighbours (-1 none; -3 where an edge has more than
                                   // two triangles) and the largest |grad depth| of it and them
uniform float reach;
uniform float depth_slack;
uniform float slope_slack;         // px per unit |grad depth| (see SLOPE_SLACK)
layout(location = 0) out uint flag;
float cross2(vec2 a, vec2 b) { return a.x * b.y - a.y * b.x; }
void main() {
    ivec2 pix = ivec2(gl_FragCoord.xy);
    int g = texelFetch(dst_ids, pix, 0).r;
    if (g == tri) discard;
    vec4 ag = g >= 0 ? texelFetch(adj_buf, g) : vec4(-3.0);
    uvec4 tt = texelFetch(tri_buf, tri);
    uint orient = (tt.w >> 3) & 3u;
    // an edge neighbour of g with g's orientation lies across the shared edge: it covers no
    // centre that is not near g's own edges (those are flagged by pass 2)
    if (g >= 0 && any(equal(ag.xyz, vec3(float(tri)))) && ((texelFetch(tri_buf, g).w >> 3) & 3u) == orient) discard;
    vec3 pa = texelFetch(dst_buf, int(tt.x)).xyz, pb = texelFetch(dst_buf, int(tt.y)).xyz;
    vec3 pc = texelFetch(dst_buf, int(tt.z)).xyz;
    vec2 p = gl_FragCoord.xy - 0.5;
    vec2 e1 = pb.xy - pa.xy, e2 = pc.xy - pa.xy, e3 = pc.xy - pb.xy, q = p - pa.xy;
    float area = cross2(e1, e2);
    float l1 = length(e1), l2 = length(e2), l3 = length(e3);
    float sg = sign(area);
    // signed distance to the triangle's edges (positive inside): farther than reach -> not near
    float dist = min(min(sg * cross2(e1, q) / max(l1, 1e-30), sg * cross2(e3, p - pb.xy) / max(l3, 1e-30)),
                     sg * cross2(q, e2) / max(l2, 1e-30));
    if (dist < -reach) discard;
    if (g >= 0 && abs(area) / max(max(l1, l2), l3) >= 0.05) {
        float u = cross2(q, e2) / area, v = cross2(e1, q) / area;
        float z = pa.z + u * (pb.z - pa.z) + v * (pc.z - pa.z);
        vec2 grad = vec2((pb.z - pa.z) * e2.y - (pc.z - pa.z) * e1.y, (pc.z - pa.z) * e1.x - (pb.z - pa.z) * e2.x) / area;
        float zg = texelFetch(dst_z, pix, 0).r;
        if (z > zg + depth_slack + slope_slack * (abs(grad.x) + abs(grad.y) + ag.w)) discard;
    }
    flag = 1u;
}
"""


class _ExactPass:
    """GL objects of the draws for one context and size (see the module docstring)."""

    def __init__(self, width: int, height: int):
        from OpenGL import GL

        self.width, self.height = width, height
        self.programs = {"ids": program(_ID_VERTEX, _ID_FRAGMENT), "map": program(_MAP_VERTEX, _MAP_FRAGMENT),
                         "code": program(_CODE_VERTEX, _CODE_FRAGMENT), "edge": program(_EDGE_VERTEX, _EDGE_FRAGMENT),
                         "id_depth": program(_CODE_VERTEX, _ID_DEPTH_FRAGMENT)}
        names = {"ids": ("scale", "offset"),
                 "map": ("scale", "offset"),
                 "code": ("dst_ids", "dst_map", "source_ids", "tri_buf", "dst_buf", "size", "reach"),
                 "id_depth": ("dst_ids",),
                 "edge": ("scale", "offset", "grow", "reach", "dst_ids", "dst_z", "tri_buf", "dst_buf", "adj_buf",
                          "depth_slack", "slope_slack")}
        self.u = {k: {n: GL.glGetUniformLocation(self.programs[k], n) for n in v} for k, v in names.items()}
        # textures read by later draws: source ids (pass 1), destination map, ids and depths (pass 2)
        self.tex = dict(zip(("src_ids", "dst_map", "dst_ids", "dst_z"), GL.glGenTextures(4)))
        for name, fmt, layout, kind in (("src_ids", GL.GL_R32I, GL.GL_RED_INTEGER, GL.GL_INT),
                                        ("dst_map", GL.GL_RG32F, GL.GL_RG, GL.GL_FLOAT),
                                        ("dst_ids", GL.GL_R32I, GL.GL_RED_INTEGER, GL.GL_INT),
                                        ("dst_z", GL.GL_R32F, GL.GL_RED, GL.GL_FLOAT)):
            GL.glBindTexture(GL.GL_TEXTURE_2D, self.tex[name])
            GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, fmt, width, height, 0, layout, kind, None)
            for k in (GL.GL_TEXTURE_MIN_FILTER, GL.GL_TEXTURE_MAG_FILTER):
                GL.glTexParameteri(GL.GL_TEXTURE_2D, k, GL.GL_NEAREST)
        GL.glBindTexture(GL.GL_TEXTURE_2D, 0)
        self.rb = dict(zip(("src_depth", "dst_depth", "code", "edge", "id_depth"), GL.glGenRenderbuffers(5)))
        for name, fmt in (("src_depth", GL.GL_DEPTH_COMPONENT32F), ("dst_depth", GL.GL_DEPTH_COMPONENT32F),
                          ("code", GL.GL_R8UI), ("edge", GL.GL_R8UI), ("id_depth", GL.GL_DEPTH_COMPONENT32F)):
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, self.rb[name])
            GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, fmt, width, height)
        self.fbo = dict(zip(("ids", "map", "code", "edge"), GL.glGenFramebuffers(4)))
        for fbo, colors, depth in (("ids", ["tex:src_ids"], "src_depth"),
                                   ("map", ["tex:dst_map", "tex:dst_ids", "tex:dst_z"], "dst_depth"),
                                   ("code", ["rb:code"], "dst_depth"), ("edge", ["rb:edge"], "id_depth")):
            GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo[fbo])
            for k, obj in enumerate(colors):
                kind, name = obj.split(":")
                if kind == "tex":
                    GL.glFramebufferTexture2D(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0 + k, GL.GL_TEXTURE_2D,
                                              self.tex[name], 0)
                else:
                    GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0 + k, GL.GL_RENDERBUFFER,
                                                 self.rb[name])
            if depth is not None:
                GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER,
                                             self.rb[depth])
            GL.glDrawBuffers(len(colors), np.array([GL.GL_COLOR_ATTACHMENT0 + k for k in range(len(colors))],
                                                   np.uint32))
            self._check(fbo)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        self.vbo_src, self.vbo_dst, self.ebo, self.tri_buf, self.adj_buf = GL.glGenBuffers(5)
        # vertex arrays: pass 1 (source positions), pass 2 (destination, source), the others fetch everything
        self.vao_src, self.vao_map, self.vao_empty = GL.glGenVertexArrays(3)
        for vao, attributes in ((self.vao_src, (self.vbo_src,)), (self.vao_map, (self.vbo_dst, self.vbo_src))):
            GL.glBindVertexArray(vao)
            for k, vbo in enumerate(attributes):
                GL.glBindBuffer(GL.GL_ARRAY_BUFFER, vbo)
                GL.glEnableVertexAttribArray(k)
                GL.glVertexAttribPointer(k, 3, GL.GL_FLOAT, GL.GL_FALSE, 16, None)   # (n, 4) rows, padded
            GL.glBindBuffer(GL.GL_ELEMENT_ARRAY_BUFFER, self.ebo)
        GL.glBindVertexArray(0)
        # buffer textures over the vertex and per-triangle buffers (one RGBA texel per vertex / triangle)
        self.tbo = dict(zip(("dst", "src", "tri", "adj"), GL.glGenTextures(4)))
        for name, buf, fmt in (("dst", self.vbo_dst, GL.GL_RGBA32F), ("src", self.vbo_src, GL.GL_RGBA32F),
                               ("tri", self.tri_buf, GL.GL_RGBA32UI), ("adj", self.adj_buf, GL.GL_RGBA32F)):
            GL.glBindBuffer(GL.GL_TEXTURE_BUFFER, buf)
            GL.glBufferData(GL.GL_TEXTURE_BUFFER, 4, None, GL.GL_DYNAMIC_DRAW)   # storage before attaching
            GL.glBindTexture(GL.GL_TEXTURE_BUFFER, self.tbo[name])
            GL.glTexBuffer(GL.GL_TEXTURE_BUFFER, fmt, buf)
        GL.glBindTexture(GL.GL_TEXTURE_BUFFER, 0)
        GL.glBindBuffer(GL.GL_TEXTURE_BUFFER, 0)
        self.nbytes = {}   # bytes held by each buffer
        self.faces = None
        self.rows = {}     # padded upload arrays, reused
        # read-back buffers of the box (see run), views of these
        self.buf = {"ids": np.empty(height * width, np.int32), "code": np.empty(height * width, np.uint8),
                    "edge": np.empty(height * width, np.uint8)}

    @staticmethod
    def _check(name):
        from OpenGL import GL

        status = GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER)
        if status != GL.GL_FRAMEBUFFER_COMPLETE:
            raise BackendError(f"{name} framebuffer incomplete (status {status:#x}); integer / float targets unsupported?")

    def _upload(self, src, dst, faces, tri, adj):
        from OpenGL import GL

        for vbo, name, data in ((self.vbo_src, "src", src), (self.vbo_dst, "dst", dst), (self.tri_buf, "tri", tri),
                                (self.adj_buf, "adj", adj)):
            if name in ("src", "dst"):   # (n, 4) float32 rows, one buffer-texture texel per vertex
                rows = self.rows.get(name)
                if rows is None or len(rows) != len(data):
                    rows = self.rows[name] = np.zeros((len(data), 4), np.float32)
                rows[:, :3] = data
                data = rows
            GL.glBindBuffer(GL.GL_ARRAY_BUFFER, vbo)
            if self.nbytes.get(name) != data.nbytes:
                GL.glBufferData(GL.GL_ARRAY_BUFFER, data.nbytes, data, GL.GL_DYNAMIC_DRAW)
                self.nbytes[name] = data.nbytes
            else:
                GL.glBufferSubData(GL.GL_ARRAY_BUFFER, 0, data.nbytes, data)
        if self.faces is None or self.faces.shape != faces.shape or not np.array_equal(self.faces, faces):
            GL.glBindVertexArray(self.vao_src)  # the element buffer binding is VAO state
            idx = np.ascontiguousarray(faces, dtype=np.uint32)
            GL.glBufferData(GL.GL_ELEMENT_ARRAY_BUFFER, idx.nbytes, idx, GL.GL_STATIC_DRAW)
            GL.glBindVertexArray(0)
            self.faces = faces.copy()

    def _textures(self, u, bindings):
        """Bind ``(uniform, target, texture)`` triples to units 0, 1, ... and point the samplers at them."""
        from OpenGL import GL

        for unit, (name, target, tex) in enumerate(bindings):
            GL.glActiveTexture(GL.GL_TEXTURE0 + unit)
            GL.glBindTexture(target, tex)
            GL.glUniform1i(u[name], unit)
        GL.glActiveTexture(GL.GL_TEXTURE0)

    def run(self, src, dst, faces, tri, adj, fill: float, out_map: np.ndarray, edge_pass: bool = True, region=None):
        """Draw the passes (pass 3 only with ``edge_pass``) inside the destination's box; fills ``out_map``.

        ``region``: ``(x0, y0, x1, y1)`` pixels (x1, y1 excluded), optional: the box is cut to it.

        Returns the box ``(x0, y0, bw, bh)`` (pixels; see :func:`_box`) and this pass's ``ids``,
        ``code`` and ``edge`` arrays of it, ``(bh, bw)`` (``edge`` as the last pass 3 left it
        without ``edge_pass``); outside the box nothing is covered (``out_map`` is ``fill`` there).
        """
        from OpenGL import GL
        from OpenGL.raw.GL.VERSION.GL_1_0 import glReadPixels

        w, h = self.width, self.height
        T2, TB = GL.GL_TEXTURE_2D, GL.GL_TEXTURE_BUFFER
        self._upload(src, dst, faces, tri, adj)
        GL.glViewport(0, 0, w, h)
        exact_raster_state(GL)
        GL.glDisable(GL.GL_CULL_FACE)
        GL.glEnable(GL.GL_SCISSOR_TEST)
        m = len(faces)
        # 1. source ids, in the box that the source positions of pass 2 read (clears and draws only there)
        GL.glScissor(*_box(src, faces, w, h))
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo["ids"])
        GL.glClearBufferiv(GL.GL_COLOR, 0, np.array([-1, 0, 0, 0], np.int32))
        GL.glClearBufferfv(GL.GL_DEPTH, 0, np.ones(1, np.float32))
        GL.glUseProgram(self.programs["ids"])
        u = self.u["ids"]
        scale, offset = _unflipped_transform(src, w, h)
        GL.glUniform3f(u["scale"], *scale)
        GL.glUniform3f(u["offset"], *offset)
        GL.glBindVertexArray(self.vao_src)
        GL.glDrawElements(GL.GL_TRIANGLES, 3 * m, GL.GL_UNSIGNED_INT, None)
        # 2. destination: map, ids, depth (in the destination's box from here on)
        box = _box(dst, faces, w, h, region)
        x0, y0, bw, bh = box
        GL.glScissor(*box)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo["map"])
        GL.glClearBufferfv(GL.GL_COLOR, 0, np.array([fill, fill, 0.0, 0.0], np.float32))
        GL.glClearBufferiv(GL.GL_COLOR, 1, np.array([-1, 0, 0, 0], np.int32))
        GL.glClearBufferfv(GL.GL_COLOR, 2, np.zeros(4, np.float32))
        GL.glClearBufferfv(GL.GL_DEPTH, 0, np.ones(1, np.float32))
        GL.glUseProgram(self.programs["map"])
        u = self.u["map"]
        scale, offset = _unflipped_transform(dst, w, h)
        GL.glUniform3f(u["scale"], *scale)
        GL.glUniform3f(u["offset"], *offset)
        GL.glBindVertexArray(self.vao_map)
        GL.glDrawElements(GL.GL_TRIANGLES, 3 * m, GL.GL_UNSIGNED_INT, None)
        GL.glBindVertexArray(self.vao_empty)
        # the code of every covered pixel centre, from its id and source position
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo["code"])
        GL.glClearBufferuiv(GL.GL_COLOR, 0, np.zeros(4, np.uint32))
        GL.glDepthFunc(GL.GL_GREATER)
        GL.glDepthMask(GL.GL_FALSE)
        GL.glUseProgram(self.programs["code"])
        u = self.u["code"]
        GL.glUniform2f(u["size"], float(w), float(h))
        GL.glUniform1f(u["reach"], EDGE_TOLERANCE + FLAG_SLACK)
        self._textures(u, (("dst_ids", T2, self.tex["dst_ids"]), ("dst_map", T2, self.tex["dst_map"]),
                           ("source_ids", T2, self.tex["src_ids"]), ("tri_buf", TB, self.tbo["tri"]),
                           ("dst_buf", TB, self.tbo["dst"])))
        GL.glDrawArrays(GL.GL_TRIANGLES, 0, 3)
        GL.glDepthFunc(GL.GL_LESS)
        GL.glDepthMask(GL.GL_TRUE)
        GL.glDisable(GL.GL_DEPTH_TEST)
        # 3. triangles near pixel centres that GL gave to another triangle (no depth test)
        if edge_pass:
            self._edge_pass(scale, offset, m)
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glDisable(GL.GL_SCISSOR_TEST)
        GL.glBindVertexArray(0)
        # read back the box: the map into out_map's rows (the rest filled here), the others packed
        ids, code, edge = (self.buf[k][:bw * bh].reshape(bh, bw) for k in ("ids", "code", "edge"))
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        if bw and bh:
            if edge_pass:
                glReadPixels(x0, y0, bw, bh, GL.GL_RED_INTEGER, GL.GL_UNSIGNED_BYTE, ctypes.c_void_p(edge.ctypes.data))
            GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo["code"])
            glReadPixels(x0, y0, bw, bh, GL.GL_RED_INTEGER, GL.GL_UNSIGNED_BYTE, ctypes.c_void_p(code.ctypes.data))
            GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo["map"])
            GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT1)
            glReadPixels(x0, y0, bw, bh, GL.GL_RED_INTEGER, GL.GL_INT, ctypes.c_void_p(ids.ctypes.data))
            GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
            GL.glPixelStorei(GL.GL_PACK_ROW_LENGTH, w)
            glReadPixels(x0, y0, bw, bh, GL.GL_RG, GL.GL_FLOAT, ctypes.c_void_p(out_map[y0, x0:].ctypes.data))
            GL.glPixelStorei(GL.GL_PACK_ROW_LENGTH, 0)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 4)  # the GL default, which other readers assume
        out_map[:y0] = fill
        out_map[y0 + bh:] = fill
        out_map[y0:y0 + bh, :x0] = fill
        out_map[y0:y0 + bh, x0 + bw:] = fill
        for unit in range(5):
            GL.glActiveTexture(GL.GL_TEXTURE0 + unit)
            GL.glBindTexture(T2, 0)
            GL.glBindTexture(TB, 0)
        GL.glActiveTexture(GL.GL_TEXTURE0)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        return box, ids, code, edge

    def _edge_pass(self, scale, offset, m):
        """Pass 3 (see the module docstring) into the ``edge`` target (depth test off, the box scissored)."""
        from OpenGL import GL

        T2, TB = GL.GL_TEXTURE_2D, GL.GL_TEXTURE_BUFFER
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, self.fbo["edge"])
        GL.glClearBufferuiv(GL.GL_COLOR, 0, np.zeros(4, np.uint32))
        skip = m <= ID_DEPTH_LIMIT
        if skip:   # the id codes into the depth buffer (colour untouched), then NOTEQUAL against them
            GL.glEnable(GL.GL_DEPTH_TEST)
            GL.glDepthFunc(GL.GL_ALWAYS)
            GL.glDepthMask(GL.GL_TRUE)
            GL.glColorMask(GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE, GL.GL_FALSE)
            GL.glUseProgram(self.programs["id_depth"])
            self._textures(self.u["id_depth"], (("dst_ids", T2, self.tex["dst_ids"]),))
            GL.glDrawArrays(GL.GL_TRIANGLES, 0, 3)
            GL.glColorMask(GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE, GL.GL_TRUE)
            GL.glDepthFunc(GL.GL_NOTEQUAL)
            GL.glDepthMask(GL.GL_FALSE)
        GL.glUseProgram(self.programs["edge"])
        u = self.u["edge"]
        GL.glUniform3f(u["scale"], *scale)
        GL.glUniform3f(u["offset"], *offset)
        GL.glUniform1f(u["grow"], EDGE_TOLERANCE + FLAG_SLACK + GROW_SLACK)
        GL.glUniform1f(u["reach"], EDGE_TOLERANCE + FLAG_SLACK)
        GL.glUniform1f(u["depth_slack"], DEPTH_SLACK)
        GL.glUniform1f(u["slope_slack"], SLOPE_SLACK)
        self._textures(u, (("dst_ids", T2, self.tex["dst_ids"]), ("dst_z", T2, self.tex["dst_z"]),
                           ("tri_buf", TB, self.tbo["tri"]), ("dst_buf", TB, self.tbo["dst"]),
                           ("adj_buf", TB, self.tbo["adj"])))
        GL.glDrawArrays(GL.GL_TRIANGLES, 0, 3 * m)
        if skip:
            GL.glDepthFunc(GL.GL_LESS)
            GL.glDepthMask(GL.GL_TRUE)
            GL.glDisable(GL.GL_DEPTH_TEST)


BOX_PAD = 2
"""px: the boxes the passes draw in hold the mesh's bounding box grown by this (pass 2 reads the
source ids at the pixel centres around a source position, which lies within the source mesh's box)."""


def _box(v, faces, w: int, h: int, region=None) -> tuple[int, int, int, int]:
    """``(x0, y0, bw, bh)``: the pixels (columns ``x0 .. x0 + bw - 1``, rows ``y0 ..``) of the bounding box of
    the corners of ``faces`` (``v``'s ``(x, y)``) grown by :data:`BOX_PAD`, clipped to the ``w x h`` image
    and to ``region`` (``(x0, y0, x1, y1)`` px, x1 and y1 excluded; optional), ``bw`` or ``bh`` 0 if
    nothing is left. Window pixel ``(j, i)`` is image pixel centre ``(x=j, y=i)``
    (:func:`~facegeo.render.glmap._unflipped_transform`)."""
    xs, ys = np.take(v[:, 0], faces), np.take(v[:, 1], faces)
    lo = np.floor([xs.min(), ys.min()]) - BOX_PAD
    hi = np.ceil([xs.max(), ys.max()]) + BOX_PAD
    ax0, ay0, ax1, ay1 = (0, 0, w, h) if region is None else region
    x0, y0 = int(min(max(lo[0], ax0), ax1)), int(min(max(lo[1], ay0), ay1))
    x1, y1 = int(min(max(hi[0] + 1, x0), ax1)), int(min(max(hi[1] + 1, y0), ay1))
    return x0, y0, x1 - x0, y1 - y0


def _edges(v, faces):
    """The edge vectors ``v1 - v0`` and ``v2 - v0`` of each triangle of ``faces``, one ``(m,)`` float64 array
    per coordinate of ``v`` (n, c): two lists of ``c`` (gathered by column, cheaper than ``v[faces]``)."""
    e1, e2 = [], []
    for c in range(v.shape[1]):
        q = np.take(v[:, c], faces)
        e1.append(q[:, 1] - q[:, 0])
        e2.append(q[:, 2] - q[:, 0])
    return e1, e2


def _signed_areas(v, faces):
    """Twice the signed image-space area ``(m,)`` float64 of each triangle of ``v`` (n, 3)."""
    (e1x, e1y), (e2x, e2y) = _edges(v[:, :2], faces)
    return e1x * e2y - e1y * e2x


def map_points(src, dst, faces, tri, x, y):
    """Source positions ``(k, 3)`` float64 of destination pixel centres ``(x, y)`` on triangles ``tri``.

    The affine map of each triangle (destination image position -> source x, y, depth), evaluated
    in float64 through the barycentric weights of the centre in the destination triangle.
    """
    f = faces[tri]
    a, b, c = dst[f[:, 0], :2], dst[f[:, 1], :2], dst[f[:, 2], :2]
    e1, e2 = b - a, c - a
    qx, qy = x - a[:, 0], y - a[:, 1]
    area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    inv = 1.0 / np.where(area == 0, 1.0, area)
    u = (qx * e2[:, 1] - qy * e2[:, 0]) * inv
    v = (e1[:, 0] * qy - e1[:, 1] * qx) * inv
    s0 = src[f[:, 0]]
    return s0 + u[:, None] * (src[f[:, 1]] - s0) + v[:, None] * (src[f[:, 2]] - s0)


def gl_flags(src, dst, faces, size, *, backend: str = "auto", fill: float = OUTSIDE, out_map=None):
    """The GL draws alone: GL's map, destination ids and the per-pixel flags (module docstring).

    Parameters
    ----------
    src, dst : (n, 3) float64, px; faces : (m, 3) int64 (at least one); size : (height, width)
    backend : {"auto", "egl", "osmesa"}
    fill : float
        Map value where the destination is not covered.
    out_map : (H, W, 2) float32, optional

    Returns
    -------
    ids : (H, W) int32
        GL's destination triangle per pixel centre (-1 background), before any re-decision.
    code : (H, W) uint8
        Bit 0 valid for sure, bit 1 the exact visibility test must decide, bit 2 near an edge of
        its own triangle.
    edge : (H, W) uint8
        1 where another triangle, not clearly behind, comes within the edge tolerance.
    unflipped : (m,) bool
        Triangles whose orientation is the same in both views (float64).

    """
    h, w = size
    if out_map is None:
        out_map = np.empty((h, w, 2), np.float32)
    (x0, y0, bw, bh), ids_b, code_b, edge_b, unflipped, _info = _draw(src, dst, faces, size, backend, fill, out_map)
    ids, code, edge = np.full((h, w), -1, np.int32), np.zeros((h, w), np.uint8), np.zeros((h, w), np.uint8)
    inner = np.s_[y0:y0 + bh, x0:x0 + bw]
    ids[inner], code[inner], edge[inner] = ids_b, code_b, edge_b
    return ids, code, edge, unflipped


def _draw(src, dst, faces, size, backend, fill, out_map, dst_info=None, edge_pass=True, digest=None, region=None):
    """The GL draws: the destination's box ``(x0, y0, bw, bh)`` and its ``(bh, bw)`` GL ids, code and
    edge flags (:meth:`_ExactPass.run`; :func:`gl_flags` over the whole image), ``unflipped`` and the
    destination's edge neighbours and depth-slope bound (``dst_info``, :func:`_slope_bound`'s result,
    computed unless given)."""
    h, w = size
    neighbours, bound, area_d = dst_info if dst_info is not None else _slope_bound(dst, faces, digest)
    sign_s = np.sign(_signed_areas(src, faces))
    sign_d = np.sign(area_d)
    unflipped = sign_s == sign_d
    tri = np.empty((len(faces), 4), np.uint32)
    tri[:, :3] = faces
    tri[:, 3] = ((sign_s + 1).astype(np.uint32) | (unflipped.astype(np.uint32) << 2)
                 | ((sign_d + 1).astype(np.uint32) << 3))
    adj = np.empty((len(faces), 4), np.float32)
    adj[:, :3] = neighbours
    adj[:, 3] = bound
    with current_context(w, h, backend) as key:
        p = _passes.get(key)
        if p is None:
            try:
                p = _ExactPass(w, h)
            except BackendError:
                raise
            except Exception as exc:  # noqa: BLE001  (a driver without what the shaders need)
                raise BackendError(f"the exact GL map pass cannot be set up on this context: "
                                   f"{type(exc).__name__}: {str(exc)[:300]}") from None
            _passes[key] = p
        box, ids, code, edge = p.run(src, dst, faces, tri, adj, float(fill), out_map, edge_pass=edge_pass,
                                     region=region)
    return box, ids, code, edge, unflipped, (neighbours, bound, area_d)


_adjacency: dict = {}               # (faces bytes digest) -> (m, 3) edge neighbours


def _digest(a: np.ndarray) -> bytes:
    """A 16-byte hash of an array's contents (cache keys)."""
    import hashlib

    return hashlib.blake2b(np.ascontiguousarray(a).tobytes(), digest_size=16).digest()


_seen_faces: list = []              # [(faces copy, digest)], the last few face arrays hashed (newest first)


def _faces_digest(faces: np.ndarray) -> bytes:
    """:func:`_digest` of a face array, remembered for the last few arrays (a video maps the same faces every
    frame: comparing them with a kept copy is cheaper than hashing them again)."""
    seen = list(_seen_faces)            # one read: another thread may replace it meanwhile
    for kept, digest in seen:
        if kept.shape == faces.shape and kept.dtype == faces.dtype and np.array_equal(kept, faces):
            return digest
    digest = _digest(faces)
    _seen_faces[:] = [(faces.copy(), digest)] + seen[:3]
    return digest


def edge_neighbours(faces, digest: bytes | None = None) -> np.ndarray:
    """The triangles across each triangle's edges: ``(m, 3)`` int64, -1 on a boundary edge, -3 in all
    three slots of a triangle with an edge shared by more than two triangles. Cached per face array
    (``digest``: its :func:`_digest`, if already known)."""
    key = digest if digest is not None else _faces_digest(faces)
    if key in _adjacency:
        return _adjacency[key]
    m = len(faces)
    a = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])   # edge k of triangle t at k m + t
    a.sort(axis=1)
    _u, inv, count = np.unique(a, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    order = np.argsort(inv, kind="stable")
    start = np.cumsum(count) - count
    owner = order % m
    out = np.full((m, 3), -1, np.int64)
    pairs = np.flatnonzero(count == 2)
    e0, e1 = order[start[pairs]], order[start[pairs] + 1]
    out[e0 % m, e0 // m] = e1 % m
    out[e1 % m, e1 // m] = e0 % m
    crowded = np.unique(owner[np.isin(inv[order], np.flatnonzero(count > 2))])
    out[crowded] = -3
    if len(_adjacency) > 8:
        _adjacency.clear()
    _adjacency[key] = out
    return out


@contextmanager
def faces_subset(faces, keep):
    """The triangles ``faces[keep]`` for a map drawn with part of a mesh, their edge neighbours known.

    A context manager yielding ``(m', 3)`` int64 (contiguous). While it is open, the edge
    neighbours of the subset (:func:`edge_neighbours`) are those of ``faces`` renumbered (one
    whole-mesh table, not a new table per subset); on exit they leave the cache again. Exact
    unless an edge of ``faces`` has three triangles (then the subset's own table is built).
    ``keep``: ``(m,)`` bool.
    """
    keep = np.asarray(keep, bool)
    near = np.ascontiguousarray(faces[keep])
    full = edge_neighbours(faces)
    key = None
    if not (full == -3).any():
        renumber = np.full(len(faces) + 1, -1, np.int64)       # the last entry: -1 (no neighbour) stays -1
        renumber[np.flatnonzero(keep)] = np.arange(len(near))
        key = _faces_digest(near)
        if key in _adjacency:
            key = None                         # already cached: left as it is
        else:
            _adjacency[key] = renumber[full[keep]]
    try:
        yield near
    finally:
        if key is not None:
            _adjacency.pop(key, None)


def _slope_bound(dst, faces, digest=None):
    """Edge neighbours ``(m, 3)``, ``(m,)`` the largest ``|dz/dx| + |dz/dy|`` of each triangle and its edge
    neighbours in the destination view (inf for degenerate triangles), and :func:`_signed_areas` of ``dst``."""
    neighbours = edge_neighbours(faces, digest)
    (e1x, e1y, e1z), (e2x, e2y, e2z) = _edges(dst, faces)
    area = e1x * e2y - e1y * e2x   # as _signed_areas
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = (np.abs(e1z * e2y - e2z * e1y) + np.abs(e2z * e1x - e1z * e2x)) / np.abs(area)
    slope = np.where(np.isfinite(slope), slope, np.inf)
    around = np.where(neighbours >= 0, slope[np.maximum(neighbours, 0)], 0.0)
    # elementwise over the columns (a reduction over the short axis is several times slower)
    bound = np.maximum(np.maximum(slope, around[:, 0]), np.maximum(around[:, 1], around[:, 2]))
    return neighbours, bound, area


def _boxes_holding(v, faces, x, y, integer: bool = False) -> np.ndarray:
    """``(c,)`` int64, ascending: the triangles of ``v`` whose bounding box can hold one of the points ``(x, y)``.

    A superset of the triangles that can cover a point (those whose box holds it): on a 1 px grid,
    a triangle's box spans the cells ``floor(min) .. floor(max)`` and is kept if any point lies in
    those cells (an integral image of the point counts). ``integer``: the points are pixel centres,
    so the box spans ``ceil(min) .. floor(max)`` exactly. ``(k,)`` float64 points; none: no triangles.
    """
    if not len(x):
        return np.zeros(0, np.int64)
    cx, cy = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    gx0, gy0 = int(cx.min()), int(cy.min())
    gw, gh = int(cx.max()) - gx0 + 1, int(cy.max()) - gy0 + 1
    counts = np.zeros((gh + 1, gw + 1), np.int32)
    np.add.at(counts, (cy - gy0 + 1, cx - gx0 + 1), 1)
    integral = counts.cumsum(0).cumsum(1)
    low = np.ceil if integer else np.floor
    span = []
    for c, origin, n in ((0, gx0, gw), (1, gy0, gh)):
        q = np.take(v[:, c], faces)
        lo = low(np.minimum(np.minimum(q[:, 0], q[:, 1]), q[:, 2])).astype(np.int64) - origin
        hi = np.floor(np.maximum(np.maximum(q[:, 0], q[:, 1]), q[:, 2])).astype(np.int64) - origin + 1
        span += [np.clip(lo, 0, n), np.clip(hi, 0, n)]
    lox, hix, loy, hiy = span
    held = integral[hiy, hix] - integral[loy, hix] - integral[hiy, lox] + integral[loy, lox]
    return np.flatnonzero((held > 0) & (hix > lox) & (hiy > loy))


def _front_among(v, faces, x, y) -> np.ndarray:
    """:func:`~facegeo.render.raster.front_triangles`'s triangle ``(k,)`` int64 at pixel centres ``(x, y)``,
    searched among the triangles whose boxes hold one (:func:`_boxes_holding`; the others cover none of
    them, and the kept ones stay in index order, so ties go to the same triangle)."""
    keep = _boxes_holding(v, faces, x, y, integer=True)
    best, _depth = _front_triangles(v, faces[keep], x, y)
    return np.where(best >= 0, keep[np.maximum(best, 0)], -1)


def _near_edge_owner(dst, faces, neighbours, bound, g, x, y):
    """The exact rule's triangle at pixel centres near an edge of their GL triangle ``g``, among ``g``
    and its edge neighbours; ``settled`` False where that choice cannot be trusted.

    Pass 3 found no triangle within the edge tolerance of these centres, other than ``g``'s
    same-orientation edge neighbours, that is not behind ``g`` by more than its slack
    (``DEPTH_SLACK + SLOPE_SLACK x (|grad T| + bound[g])``). A triangle that covers the centre
    comes within the tolerance, so every other covering triangle lies that far behind ``g``'s plane;
    the nearest covering candidate (exact inside test and depth, ties to the smaller index, as
    :func:`~facegeo.render.raster.front_triangles`) is then the exact owner if it lies no deeper than
    ``g``'s plane plus ``DEPTH_SLACK + (SLOPE_SLACK - EDGE_TOLERANCE) x bound[g]`` (GL's depth of
    ``g`` errs by at most ``EDGE_TOLERANCE x |grad g|``). Centres no candidate covers, candidates
    deeper than that, and triangles with crowded edges are left unsettled (searched in full).
    ``g`` (k,) int; ``x``, ``y`` (k,) float64 the centres (px).
    """
    from .reference import _setup

    k = len(g)
    if not k:
        return np.zeros(0, np.int64), np.zeros(0, bool)
    cand = np.concatenate([g[:, None].astype(np.int64), neighbours[g]], axis=1)   # (k, 4), -1 / -3: none
    # the reference's inside test and depth of the candidates (as reference.sample_triangles), with
    # g's plane (column 0, always a triangle) from the same setup
    have = (cand >= 0).ravel()
    row = np.flatnonzero(have) // 4
    t = cand.ravel()[have]
    pt = dst[faces[t]]
    ca, cb, cc, owned, zx, zy, z0 = _setup(pt)
    px, py = x[row], y[row]
    ok = np.ones(len(t), bool)
    for e in range(3):
        fe = ca[:, e] * px + cb[:, e] * py + cc[:, e]
        ok &= (fe > 0) | ((fe == 0) & owned[:, e])
    e0, e1 = pt[:, 1, :2] - pt[:, 0, :2], pt[:, 2, :2] - pt[:, 0, :2]
    ok &= (e0[:, 0] * e1[:, 1] - e0[:, 1] * e1[:, 0]) != 0
    zt = zx * px + zy * py + z0
    depth = np.full(4 * k, np.inf)
    depth[have] = np.where(ok, zt, np.inf)
    depth = depth.reshape(k, 4)
    best_z = depth.min(axis=1)
    big = np.iinfo(np.int64).max
    best = np.where(depth == best_z[:, None], cand, big).min(axis=1)
    first = np.cumsum(have) - 1            # index into t of each (point, candidate) entry
    plane = zt[first[0::4]]                # g's plane at the centre
    settled = (np.isfinite(best_z) & (neighbours[g, 0] != -3)
               & (best_z <= plane + DEPTH_SLACK + (SLOPE_SLACK - EDGE_TOLERANCE) * bound[g]))
    return np.where(settled, best, -1), settled


def gl_exact_backward_map(src, dst, faces, size, *, backend: str = "auto", margin: float = 1e-2,
                          fill: float = OUTSIDE, out=None, stats: dict | None = None, region=None,
                          defer: bool = False):
    """The exact backward map (exact raster, exact visibility) with the per-pixel work on GL (module docstring).

    Gives :func:`facegeo.flow.backward_map`'s ``method="gl"`` result (exact visibility): the
    destination triangle at every pixel centre decided as the reference decides it, validity by
    :func:`~facegeo.flow.maps.visible_exact`'s rule; the map is GL's float32 interpolation except
    on the pixels the CPU re-evaluates (float64).

    Parameters
    ----------
    src, dst : (n, 3) float64
        The same surface in the source and destination image spaces (x px, y px, depth px);
        validated by the caller.
    faces : (m, 3) int64
    size : (height, width)
    backend : {"auto", "egl", "osmesa"}
    margin : float, px
        Depth margin of :func:`~facegeo.render.raster.visible_points`.
    fill : float
        Source coordinate written where the destination is not covered.
    out : ((H, W, 2) float32, (H, W) bool), optional
        C-contiguous output arrays (checked by the caller).
    region : (rows, cols) slices, optional
        Only these pixels are needed (``np.s_[r0:r1, c0:c1]``, within the image; checked by the
        caller): the draws and the CPU's work stay inside them (a mouth window of a frame), where
        the result is the whole map's; outside, nothing is covered (``fill``, not valid).
    defer : bool
        Return, once the GL draws are done, a function of no arguments that does the CPU's part
        (re-decisions, exact visibility) and returns the pair, so that another thread may do it
        while this one draws the next map (the GL context stays with this thread). The result is
        the same; the destination's re-decision is then neither reused nor kept for a next call.
    stats : dict, optional
        Filled with the counts of re-decided pixels (``suspects``; ``searched`` among all triangles,
        the rest among their GL triangle and its edge neighbours; ``changed``), of exact
        visibility tests (``exact_tested``), and the destination triangle per pixel after the
        re-decision (``triangle``, (H, W) int32, the reference rasterizer's ids); ``reused``: the
        destination was the previous call's, so its re-decision was reused (pass 3 skipped).

    Returns
    -------
    backward_map : (H, W, 2) float32
    valid : (H, W) bool

    Raises
    ------
    BackendError
        No GL context on ``backend``, or the targets are unsupported.
    """
    h, w = size
    out_map, out_valid = out if out is not None else (np.empty((h, w, 2), np.float32), np.empty((h, w), bool))
    if len(faces) == 0:
        out_map.fill(fill)
        out_valid.fill(False)
        return out_map, out_valid
    # the destination's re-decision depends on it alone: kept for the next call with the same
    # destination (a morph maps both end images onto each intermediate state)
    faces_digest = _faces_digest(faces)
    area = None if region is None else (region[1].start, region[0].start, region[1].stop, region[0].stop)
    key = (_digest(dst), faces_digest, (h, w), backend, area)
    global _last_destination
    last = _last_destination            # one read: another thread may replace it meanwhile
    if last.get("key") != key or defer:
        last = None
    box, ids, code, edge, unflipped, info = _draw(src, dst, faces, size, backend, fill, out_map,
                                                  dst_info=None if last is None else last["info"],
                                                  edge_pass=last is None, digest=faces_digest, region=area)
    if last is not None and not np.array_equal(ids, last["gl_ids"]):   # not expected: GL is deterministic
        last = None
        box, ids, code, edge, unflipped, info = _draw(src, dst, faces, size, backend, fill, out_map,
                                                      digest=faces_digest, region=area)
    if defer:      # the read-back arrays are the pass's, overwritten by its next draw
        ids, code, edge = ids.copy(), code.copy(), edge.copy()
        return lambda: _redecide(src, dst, faces, size, margin, fill, out_map, out_valid, stats, key, last, box,
                                 ids, code, edge, unflipped, info, keep=False)
    return _redecide(src, dst, faces, size, margin, fill, out_map, out_valid, stats, key, last, box, ids, code,
                     edge, unflipped, info)


def _redecide(src, dst, faces, size, margin, fill, out_map, out_valid, stats, key, last, box, ids, code, edge,
              unflipped, info, keep: bool = True):
    """The CPU's part of :func:`gl_exact_backward_map` after the draws (``keep``: the destination's
    re-decision kept for a next call with the same destination)."""
    global _last_destination
    h, w = size
    # the GL passes drew the destination's box only: pixel b of it (flat) is (x0 + b % bw, y0 + b // bw)
    x0, y0, bw, bh = box
    out_valid.fill(False)
    np.bitwise_and(code, 1, out=out_valid.view(np.uint8)[y0:y0 + bh, x0:x0 + bw])
    flat_ids = ids.ravel()

    def coords(b):
        """Image x, y (float64) of box pixels ``b``."""
        return (x0 + b % bw).astype(np.float64), (y0 + b // bw).astype(np.float64)

    def full(b):
        """Flat indices into the ``(H, W)`` image of box pixels ``b``."""
        return (y0 + b // bw) * w + x0 + b % bw

    if last is None:
        # 1. pixels whose GL triangle may differ from the exact rule's: re-decided exactly, among the
        # triangle and its edge neighbours where pass 3 saw no other triangle near (see
        # _near_edge_owner), else among all triangles
        neighbours, bound, _area = info
        near = (code.ravel() & 4) != 0
        other = edge.ravel() != 0
        local = np.flatnonzero(near & ~other)
        best_local, settled = _near_edge_owner(dst, faces, neighbours, bound, flat_ids[local], *coords(local))
        rest = np.union1d(np.flatnonzero(other), local[~settled])
        best_rest = _front_among(dst, faces, *coords(rest))
        suspect = np.concatenate([local[settled], rest])
        best = np.concatenate([best_local[settled], best_rest])
        changed = best != flat_ids[suspect]
        cp, ct = suspect[changed], best[changed].astype(np.int32)
        counts = (int(len(suspect)), int(len(rest)))
        if keep:
            _last_destination = dict(key=key, info=info, gl_ids=ids.copy(), cp=cp, ct=ct, counts=counts)
    else:
        cp, ct, counts = last["cp"], last["ct"], last["counts"]
    n_suspect, n_rest = counts
    flat_ids[cp] = ct
    flat_map = out_map.reshape(-1, 2)
    flat_valid = out_valid.reshape(-1)
    gone = full(cp[ct < 0])
    flat_map[gone] = fill
    flat_valid[gone] = False
    # 2. the exact visibility test where the shader's rule leaves doubt, and on re-decided pixels
    retest = (code.ravel() & 2) != 0
    retest[cp[ct >= 0]] = True
    retest[cp[ct < 0]] = False          # re-decided to the background: nothing to test (no triangle)
    test = np.flatnonzero(retest)
    if len(test):
        t = flat_ids[test]
        pts = map_points(src, dst, faces, t, *coords(test))
        at = full(test)
        flat_map[at] = pts[:, :2]
        flat_valid[at] = unflipped[t] & _visible_points(src, faces[_boxes_holding(src, faces, pts[:, 0], pts[:, 1])],
                                                        pts, (h, w), margin)
    if stats is not None:
        triangle = np.full((h, w), -1, np.int32)
        triangle[y0:y0 + bh, x0:x0 + bw] = ids
        stats.update(suspects=n_suspect, searched=n_rest, changed=int(len(cp)), exact_tested=int(len(test)),
                     triangle=triangle, reused=last is not None)
    return out_map, out_valid
