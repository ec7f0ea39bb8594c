// The 3D view: flat-coloured triangles and lines, and points as screen-space squares.

struct Uniforms {
    view_proj: mat4x4<f32>,
    // Viewport size in pixels (xy); zw unused.
    viewport: vec4<f32>,
};

@group(0) @binding(0) var<uniform> u: Uniforms;

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) color: vec4<f32>,
};

@vertex
fn vs_mesh(@location(0) position: vec3<f32>, @location(1) color: vec4<f32>) -> VertexOut {
    var out: VertexOut;
    out.clip = u.view_proj * vec4<f32>(position, 1.0);
    out.color = color;
    return out;
}

// Points are squares: six vertices per point (two triangles), each carrying the point's
// position and its corner's offset from it in pixels.
@vertex
fn vs_point(
    @location(0) position: vec3<f32>,
    @location(1) color: vec4<f32>,
    @location(2) offset_px: vec2<f32>,
) -> VertexOut {
    var out: VertexOut;
    let clip = u.view_proj * vec4<f32>(position, 1.0);
    // A pixel is 2 / viewport in NDC (NDC spans 2); scaled by w to undo the perspective divide.
    let offset = offset_px * 2.0 / u.viewport.xy;
    out.clip = vec4<f32>(clip.xy + offset * clip.w, clip.zw);
    out.color = color;
    return out;
}

@fragment
fn fs_color(in: VertexOut) -> @location(0) vec4<f32> {
    return in.color;
}

// Blit of the offscreen image into the GUI's render pass (a triangle covering the viewport).
struct BlitOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) uv: vec2<f32>,
};

@group(0) @binding(0) var blit_tex: texture_2d<f32>;
@group(0) @binding(1) var blit_sampler: sampler;

@vertex
fn vs_blit(@builtin(vertex_index) i: u32) -> BlitOut {
    let uv = vec2<f32>(f32((i << 1u) & 2u), f32(i & 2u));
    var out: BlitOut;
    out.clip = vec4<f32>(uv.x * 2.0 - 1.0, 1.0 - uv.y * 2.0, 0.0, 1.0);
    out.uv = uv;
    return out;
}

@fragment
fn fs_blit(in: BlitOut) -> @location(0) vec4<f32> {
    return textureSample(blit_tex, blit_sampler, in.uv);
}
