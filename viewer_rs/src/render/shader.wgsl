// Skeletons and floors of every cell, drawn in one render pass by one paint callback.
// Per-cell camera and floor come from a uniform array indexed by the instance's cell.

struct Cell {
    view_proj: mat4x4<f32>,
    inv_view_proj: mat4x4<f32>,
    eye: vec4<f32>,
    // x, z: floor centre; y: floor height; w: half extent (metres)
    floor: vec4<f32>,
    // the cell's background, which the floor is mixed into (no blending: cheaper on
    // software rasterisers)
    bg: vec4<f32>,
};

struct Globals {
    light: vec4<f32>,
    cells: array<Cell, 32>,
};

@group(0) @binding(0) var<uniform> g: Globals;

struct Inst {
    @location(2) a: vec4<f32>,     // xyz: start, w: radius at start
    @location(3) b: vec4<f32>,     // xyz: end, w: radius at end
    @location(4) color: vec4<f32>,
    @location(5) info: vec4<u32>,  // x: cell, y: 0 bone (cylinder) / 1 joint (sphere)
};

struct VOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) color: vec3<f32>,
};

// Lit per vertex: joints and bones are a few pixels wide, so per-pixel lighting would
// cost software rasterisers much and show nothing more.
fn shade(world: vec3<f32>, normal: vec3<f32>, albedo: vec3<f32>, eye: vec3<f32>) -> vec3<f32> {
    let n = normalize(normal);
    let l = normalize(g.light.xyz);
    let view = normalize(eye - world);
    // Shaded directly in egui's gamma-space framebuffer (a cheap stand-in for linear
    // lighting).
    let hemi = mix(vec3<f32>(0.38, 0.35, 0.33), vec3<f32>(0.62, 0.64, 0.68), n.y * 0.5 + 0.5);
    let diffuse = max(dot(n, l), 0.0) * 0.55;
    let h = normalize(l + view);
    let s = max(dot(n, h), 0.0);
    let s2 = s * s;
    let s4 = s2 * s2;
    let spec = s4 * s4 * s4 * 0.22;
    let f = 1.0 - max(dot(n, view), 0.0);
    let rim = f * f * f * 0.12;
    let c = albedo * (hemi + vec3<f32>(diffuse)) + vec3<f32>(spec + rim);
    return clamp(c, vec3<f32>(0.0), vec3<f32>(1.0));
}

@vertex
fn vs_mesh(@location(0) pos: vec3<f32>, @location(1) nrm: vec3<f32>, inst: Inst) -> VOut {
    var world: vec3<f32>;
    var normal: vec3<f32>;
    if (inst.info.y == 1u) {
        world = inst.a.xyz + pos * inst.a.w;
        normal = nrm;
    } else {
        // Unit cylinder along +y from 0 to 1: stretch it between a and b.
        let axis = inst.b.xyz - inst.a.xyz;
        let len = max(length(axis), 1e-6);
        let d = axis / len;
        var helper = vec3<f32>(0.0, 1.0, 0.0);
        if (abs(d.y) > 0.99) {
            helper = vec3<f32>(1.0, 0.0, 0.0);
        }
        let u = normalize(cross(d, helper));
        // (u, d, w) right-handed like the mesh's (x, y, z), so winding (and culling) holds.
        let w = cross(u, d);
        let r = mix(inst.a.w, inst.b.w, pos.y);
        world = inst.a.xyz + axis * pos.y + (u * pos.x + w * pos.z) * r;
        normal = u * nrm.x + w * nrm.z;
    }
    let cell = g.cells[inst.info.x];
    var o: VOut;
    o.clip = cell.view_proj * vec4<f32>(world, 1.0);
    o.color = shade(world, normal, inst.color.rgb, cell.eye.xyz);
    return o;
}

@fragment
fn fs_mesh(v: VOut) -> @location(0) vec4<f32> {
    return vec4<f32>(v.color, 1.0);
}

struct JOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) uv: vec2<f32>,
    @location(1) center: vec3<f32>,
    @location(2) @interpolate(flat) right: vec3<f32>,
    @location(3) @interpolate(flat) up: vec3<f32>,
    @location(4) @interpolate(flat) back: vec3<f32>,
    @location(5) @interpolate(flat) color: vec3<f32>,
    @location(6) @interpolate(flat) cell: u32,
};

@vertex
fn vs_joint(@location(0) pos: vec3<f32>, @location(1) nrm: vec3<f32>, inst: Inst) -> JOut {
    let cell = g.cells[inst.info.x];
    let c = inst.a.xyz;
    let r = inst.a.w;
    let back = normalize(cell.eye.xyz - c);
    var helper = vec3<f32>(0.0, 1.0, 0.0);
    if (abs(back.y) > 0.99) {
        helper = vec3<f32>(1.0, 0.0, 0.0);
    }
    let right = normalize(cross(helper, back));
    let up = cross(back, right);
    // The square sits on the sphere's front (towards the eye), so bones entering the
    // joint are hidden the way a real sphere would hide them; 1.15 covers the silhouette
    // a close perspective view widens.
    let world = c + (right * pos.x + up * pos.y) * (r * 1.15) + back * r;
    var o: JOut;
    o.clip = cell.view_proj * vec4<f32>(world, 1.0);
    o.uv = pos.xy * 1.15;
    o.center = c;
    o.right = right;
    o.up = up;
    o.back = back;
    o.color = inst.color.rgb;
    o.cell = inst.info.x;
    return o;
}

@fragment
fn fs_joint(v: JOut) -> @location(0) vec4<f32> {
    let d2 = dot(v.uv, v.uv);
    if (d2 > 1.0) {
        discard;
    }
    let n = v.right * v.uv.x + v.up * v.uv.y + v.back * sqrt(1.0 - d2);
    let eye = g.cells[v.cell].eye.xyz;
    return vec4<f32>(shade(v.center + n * 0.01, n, v.color, eye), 1.0);
}

// The view's background: one flat triangle over the cell's viewport, so egui need not
// paint (and blend) it first.
struct BOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) @interpolate(flat) color: vec3<f32>,
};

@vertex
fn vs_bg(@builtin(vertex_index) vi: u32, @builtin(instance_index) ci: u32) -> BOut {
    var corners = array<vec2<f32>, 3>(
        vec2<f32>(-1.0, -1.0), vec2<f32>(3.0, -1.0), vec2<f32>(-1.0, 3.0),
    );
    var o: BOut;
    o.clip = vec4<f32>(corners[vi], 1.0, 1.0);
    o.color = g.cells[ci].bg.rgb;
    return o;
}

@fragment
fn fs_bg(v: BOut) -> @location(0) vec4<f32> {
    return vec4<f32>(v.color, 1.0);
}

// The floor: a square on the floor plane around the character. World x, z come
// perspective-correct from the rasteriser, so the grid needs no per-pixel ray maths.
struct FOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) xz: vec2<f32>,
    @location(1) @interpolate(flat) cell: u32,
};

@vertex
fn vs_floor(@builtin(vertex_index) vi: u32, @builtin(instance_index) ci: u32) -> FOut {
    var corners = array<vec2<f32>, 6>(
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, -1.0), vec2<f32>(1.0, 1.0),
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, 1.0), vec2<f32>(-1.0, 1.0),
    );
    let cell = g.cells[ci];
    let c = corners[vi] * cell.floor.w;
    let world = vec3<f32>(cell.floor.x + c.x, cell.floor.y, cell.floor.z + c.y);
    var o: FOut;
    o.clip = cell.view_proj * vec4<f32>(world, 1.0);
    o.xz = world.xz;
    o.cell = ci;
    return o;
}

@fragment
fn fs_floor(v: FOut) -> @location(0) vec4<f32> {
    let cell = g.cells[v.cell];
    let p = v.xz * 2.0; // lines every half metre
    let fw = max(fwidth(p), vec2<f32>(1e-4));
    let grid = abs(fract(p - 0.5) - 0.5) / fw;
    let line = 1.0 - min(min(grid.x, grid.y), 1.0);
    let r = length(v.xz - cell.floor.xz) / cell.floor.w;
    let fade = clamp(1.0 - r, 0.0, 1.0);
    let alpha = (0.12 + 0.45 * line) * fade;
    var c = mix(cell.bg.rgb, vec3<f32>(0.62, 0.66, 0.72), alpha);
    // A soft contact shadow under the character.
    let sh = clamp(1.0 - r * 9.0, 0.0, 1.0);
    c = c * (1.0 - 0.35 * sh * sh);
    return vec4<f32>(c, 1.0);
}

// Trails: each cell's hand, foot and root paths, as a line list in world space.
struct TOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) color: vec3<f32>,
};

@vertex
fn vs_trail(@location(0) pos: vec3<f32>, @location(1) cell: u32, @location(2) color: vec4<f32>) -> TOut {
    var o: TOut;
    o.clip = g.cells[cell].view_proj * vec4<f32>(pos, 1.0);
    o.color = color.rgb;
    return o;
}

@fragment
fn fs_trail(v: TOut) -> @location(0) vec4<f32> {
    return vec4<f32>(v.color, 1.0);
}
