/* viewer.js: hivox's interactive viewer, WebGL2, no dependencies.
 *
 * Design note
 * -----------
 * Textures.  The grid travels as its own words (hivox/grid.py: shape
 * (nx, ny, nw) uint32, bit b of words[i, j, w] = voxel (i, j, 32w+b)),
 * deflated and base64-encoded by hivox/viewer/page.py.  Here they become
 * one R32UI 3D texture of width nw, height ny, depth nx (texel = one
 * 32-voxel word, the paper's "column of voxels in the channels of a texel";
 * NumPy's C order is exactly that layout, nothing is transposed).  The
 * xy-mip levels 1..top of the paper's column-preserving pyramid
 * (hierarchy.levels: each column the OR of its 2x2 children, z kept) are
 * built here with the same ORs and packed into a second R32UI 3D texture,
 * an atlas: level 1 at the origin, levels 2..top side by side along the
 * depth axis above it (atlasLayout; page.py computes the same layout to
 * budget the bytes).  Both textures are read with texelFetch only (integer
 * textures have no filtering; NEAREST, UNPACK_ALIGNMENT 1).
 *
 * The walk.  Every pixel's fragment shader casts one ray (the camera model of
 * hivox/viewer/camera.py, mirrored by cameraUniforms below) and walks the
 * pyramid top-down with the paper's adaptive column mask: traverse.glsl, a
 * port of hivox/_kernels/traverse.py documented side by side with it.  The
 * hit face gives the normal; a headlight and a key light shade it; the key
 * light's hard shadow is one more walk (any hit) from the hit point.  The
 * hierarchy slider makes the walk stop at level k (xy-mip level k, or octree
 * level k with z quantized to 2^k), the clipping sliders shrink the box the
 * walk runs in.  No per-voxel geometry exists anywhere.
 *
 * The budget.  page.py ships the finest octree level of the grid whose two
 * textures fit `max_bytes` and MAX_3D_TEXTURE_SIZE (2048 by default, the
 * common WebGL value), and names it (meta.level); the page says so on
 * screen whenever that level is not 0.  This file checks the real
 * MAX_3D_TEXTURE_SIZE of the browser and reports, never crops.
 *
 * Test hooks: window.hivoxViewer (see the API at the end): ready, frames,
 * errors, setCamera, cameraUniforms, readIndex (the debug read-back: the hit
 * cell per pixel as integers), readColor, setCanvasSize, benchmark.
 */
(function () {
  'use strict';

  const AXES = { x: 0, y: 1, z: 2 };
  const MAX_LEVELS = 16;
  const CLIP_NUDGE = 1.0 / 256.0;        // a clip plane moved into the kept voxels (see boxFor)
  const PALETTE = {
    background: [0.137, 0.153, 0.184],
    color: [0.45, 0.66, 0.95],
    cut: [0.98, 0.62, 0.33],
    mesh: [0.98, 0.80, 0.35],
  };

  // ------------------------------------------------------------ small maths
  const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
  const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
  const scale = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const norm = (a) => Math.sqrt(dot(a, a));
  const unit = (a) => scale(a, 1.0 / norm(a));
  const rad = (deg) => deg * Math.PI / 180.0;
  const fmtInt = (n) => n.toLocaleString('en-US');

  function fmtNum(v) {
    if (v === 0) return '0';
    const a = Math.abs(v);
    if (a >= 1e4 || a < 1e-3) return v.toExponential(2);
    return String(Number(v.toPrecision(4)));
  }

  function fmtBytes(n) {
    const units = ['B', 'KiB', 'MiB', 'GiB', 'TiB'];
    let u = 0;
    while (n >= 1024 && u < units.length - 1) { n /= 1024; u += 1; }
    return (u === 0 ? String(n) : n.toFixed(1)) + ' ' + units[u];
  }

  // ------------------------------------------------------- the camera model
  // Mirrors hivox/viewer/camera.py (basis, world_uniforms, grid_uniforms)
  // line for line; the test compares the two.
  function cameraBasis(cam) {
    const a = AXES[cam.up];
    const h1 = (a + 1) % 3;
    const h2 = (a + 2) % 3;
    const az = rad(cam.azimuth);
    const el = rad(cam.elevation);
    const toCam = [0, 0, 0];
    toCam[h1] = Math.cos(el) * Math.cos(az);
    toCam[h2] = Math.cos(el) * Math.sin(az);
    toCam[a] = Math.sin(el);
    const view = scale(toCam, -1);
    const up = [0, 0, 0];
    up[a] = 1;
    let right = cross(view, up);
    if (norm(right) < 1e-9) {            // looking straight along the up axis
      right = [0, 0, 0];
      right[h2] = 1;
    }
    right = unit(right);
    return { toCam, view, right, sup: cross(right, view) };
  }

  function boxOf(grid) {
    const lo = grid.origin;
    const hi = [0, 1, 2].map((a) => lo[a] + grid.shape[a] * grid.pitch[a]);
    return { lo, hi, centre: scale(add(lo, hi), 0.5), diag: norm(sub(hi, lo)) };
  }

  // camera.py fit_distance: the nearest eye that sees the whole box [lo, hi]
  function fitDistance(cam, lo, hi, aspect) {
    const { view, right, sup } = cameraBasis(cam);
    const th = Math.tan(rad(cam.fov) * 0.5);
    let reach = -Infinity;
    for (let c = 0; c < 8; c++) {
      const p = sub([(c & 4 ? hi : lo)[0], (c & 2 ? hi : lo)[1], (c & 1 ? hi : lo)[2]], cam.target);
      reach = Math.max(reach, Math.max(Math.abs(dot(p, right)) / (th * aspect), Math.abs(dot(p, sup)) / th) - dot(p, view));
    }
    return Math.max(1.08 * reach, 0.6 * norm(sub(hi, lo)), 1e-12);
  }

  function worldUniforms(cam, W, H, grid) {
    const { toCam, view, right, sup } = cameraBasis(cam);
    const th = Math.tan(rad(cam.fov) * 0.5);
    const zero = [0, 0, 0];
    if (cam.projection === 'perspective') {
      const eye = add(cam.target, scale(toCam, cam.distance));
      return {
        O0: eye, OX: zero, OY: zero,
        D0: sub(sub(view, scale(right, th * (W / H))), scale(sup, th)),
        DX: scale(right, 2 * th / H), DY: scale(sup, 2 * th / H),
      };
    }
    const box = boxOf(grid);
    const back = cam.distance + norm(sub(cam.target, box.centre)) + box.diag;
    const half = cam.distance * th;
    const plane = add(cam.target, scale(toCam, back));
    return {
      O0: sub(sub(plane, scale(right, half * (W / H))), scale(sup, half)),
      OX: scale(right, 2 * half / H), OY: scale(sup, 2 * half / H),
      D0: view, DX: zero, DY: zero,
    };
  }

  function cameraUniforms(cam, W, H, grid) {
    const wu = worldUniforms(cam, W, H, grid);
    const out = {};
    for (const k of Object.keys(wu)) {
      out[k] = [0, 1, 2].map((a) => (k === 'O0' ? (wu[k][a] - grid.origin[a]) : wu[k][a]) / grid.pitch[a]);
    }
    return out;
  }

  // ----------------------------------------------------- words and pyramid
  function base64ToBytes(text) {
    text = text.replace(/\s+/g, '');
    if (typeof Uint8Array.fromBase64 === 'function') return Uint8Array.fromBase64(text);
    const bin = atob(text);
    const out = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
    return out;
  }

  function bytesToBase64(bytes) {
    let s = '';
    const step = 0x8000;
    for (let i = 0; i < bytes.length; i += step) {
      s += String.fromCharCode.apply(null, bytes.subarray(i, i + step));
    }
    return btoa(s);
  }

  async function decode(blob) {
    const raw = base64ToBytes(blob.data);
    if (blob.encoding === 'base64') return raw;
    if (blob.encoding !== 'deflate+base64') throw new Error('unknown data encoding ' + blob.encoding);
    if (typeof DecompressionStream === 'undefined') {
      throw new Error('this browser has no DecompressionStream; write the page with compress=False');
    }
    const stream = new Blob([raw]).stream().pipeThrough(new DecompressionStream('deflate'));
    return new Uint8Array(await new Response(stream).arrayBuffer());
  }

  // xy-mip level shapes (hierarchy._levels_shapes): halve x and y, ceil,
  // until both are 1
  function levelShapes(nx, ny) {
    const out = [[nx, ny]];
    while (out[out.length - 1][0] > 1 || out[out.length - 1][1] > 1) {
      const [x, y] = out[out.length - 1];
      out.push([Math.ceil(x / 2), Math.ceil(y / 2)]);
    }
    return out;
  }

  // the atlas of levels 1..top (page.py atlas_layout is the same): level 1
  // at (0, 0), levels 2..top side by side along depth from row Y_1
  function atlasLayout(nx, ny) {
    const shapes = levelShapes(nx, ny);
    const table = [[0, 0, nx, ny]];
    let depth = 1;
    let height = 1;
    if (shapes.length > 1) {
      const [x1, y1] = shapes[1];
      table.push([0, 0, x1, y1]);
      let off = 0;
      for (let L = 2; L < shapes.length; L++) {
        table.push([off, y1, shapes[L][0], shapes[L][1]]);
        off += shapes[L][0];
      }
      depth = Math.max(x1, off);
      height = y1 + (shapes.length > 2 ? shapes[2][1] : 0);
    }
    return { shapes, table, depth, height, top: shapes.length - 1 };
  }

  // the OR pyramid, level by level from the words (hierarchy.rebuild's mip_xy)
  function buildPyramid(words, nx, ny, nw) {
    const lay = atlasLayout(nx, ny);
    const atlas = new Uint32Array(lay.depth * lay.height * nw);
    const levels = [words];
    for (let L = 1; L <= lay.top; L++) {
      const [PX, PY] = lay.shapes[L - 1];
      const [X, Y] = lay.shapes[L];
      const prev = levels[L - 1];
      const cur = new Uint32Array(X * Y * nw);
      for (let I = 0; I < X; I++) {
        for (let J = 0; J < Y; J++) {
          const dst = (I * Y + J) * nw;
          for (let a = 0; a < 2; a++) {
            const i = 2 * I + a;
            if (i >= PX) continue;
            for (let b = 0; b < 2; b++) {
              const j = 2 * J + b;
              if (j >= PY) continue;
              const src = (i * PY + j) * nw;
              for (let w = 0; w < nw; w++) cur[dst + w] |= prev[src + w];
            }
          }
        }
      }
      levels.push(cur);
      const [ox, oy] = lay.table[L];
      for (let I = 0; I < X; I++) {
        atlas.set(cur.subarray(I * Y * nw, (I + 1) * Y * nw), ((ox + I) * lay.height + oy) * nw);
      }
    }
    return { layout: lay, atlas, levels };
  }

  function popcount(v) {
    v = v - ((v >>> 1) & 0x55555555);
    v = (v & 0x33333333) + ((v >>> 2) & 0x33333333);
    return (((v + (v >>> 4)) & 0x0F0F0F0F) * 0x01010101) >>> 24;
  }

  // set cells of a displayed level: bits of an xy-mip level, or z groups of
  // zc bits of its columns for an octree level
  function countCells(level, nw, nz, zc) {
    let n = 0;
    if (zc === 1) {
      for (let i = 0; i < level.length; i++) n += popcount(level[i]);
      return n;
    }
    const groups = Math.ceil(nz / zc);
    for (let c = 0; c < level.length; c += nw) {
      for (let g = 0; g < groups; g++) {
        const b0 = g * zc;
        const b1 = Math.min(b0 + zc, nz) - 1;
        for (let w = b0 >> 5; w <= (b1 >> 5); w++) {
          const lo = Math.max(b0 - 32 * w, 0);
          const hi = Math.min(b1 - 32 * w, 31);
          const mask = ((0xFFFFFFFF >>> (31 - hi)) & (0xFFFFFFFF << lo)) >>> 0;
          if ((level[c + w] & mask) !== 0) { n += 1; break; }
        }
      }
    }
    return n;
  }

  // --------------------------------------------------------------- WebGL
  function compile(gl, type, source) {
    const sh = gl.createShader(type);
    gl.shaderSource(sh, source);
    gl.compileShader(sh);
    if (!gl.getShaderParameter(sh, gl.COMPILE_STATUS)) {
      const log = gl.getShaderInfoLog(sh);
      gl.deleteShader(sh);
      throw new Error('shader compile failed: ' + log);
    }
    return sh;
  }

  function program(gl, vsrc, fsrc) {
    const p = gl.createProgram();
    gl.attachShader(p, compile(gl, gl.VERTEX_SHADER, vsrc));
    gl.attachShader(p, compile(gl, gl.FRAGMENT_SHADER, fsrc));
    gl.linkProgram(p);
    if (!gl.getProgramParameter(p, gl.LINK_STATUS)) {
      throw new Error('shader link failed: ' + gl.getProgramInfoLog(p));
    }
    const locs = new Map();
    p.loc = (name) => {
      if (!locs.has(name)) locs.set(name, gl.getUniformLocation(p, name));
      return locs.get(name);
    };
    return p;
  }

  function texture3d(gl, w, h, d, data) {
    const t = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_3D, t);
    gl.texParameteri(gl.TEXTURE_3D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
    gl.texParameteri(gl.TEXTURE_3D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
    for (const p of [gl.TEXTURE_WRAP_S, gl.TEXTURE_WRAP_T, gl.TEXTURE_WRAP_R]) {
      gl.texParameteri(gl.TEXTURE_3D, p, gl.CLAMP_TO_EDGE);
    }
    gl.texStorage3D(gl.TEXTURE_3D, 1, gl.R32UI, w, h, d);
    gl.texSubImage3D(gl.TEXTURE_3D, 0, 0, 0, 0, w, h, d, gl.RED_INTEGER, gl.UNSIGNED_INT, data);
    return t;
  }

  // --------------------------------------------------------------- viewer
  class Viewer {
    constructor(root, meta, shaders) {
      this.root = root;
      this.meta = meta;
      this.shaders = shaders;
      this.grid = meta.grid;             // the grid shipped (octree level meta.level of the source)
      this.frames = 0;
      this.errors = [];
      this.fixedSize = null;
      this.pointers = new Map();
      this.hover = null;
      this.timer = null;
      this.lastFrameMs = null;
      this.renderQueued = false;
      this.state = {
        camera: Object.assign({}, meta.camera),
        pyramid: meta.initial.pyramid,
        level: meta.initial.level,         // relative to the shipped grid
        clip: { lo: [0, 0, 0], hi: this.grid.shape.slice() },
        shadows: meta.initial.shadows,
        edges: true,
        box: true,
        axes: true,
        mesh: meta.mesh ? meta.initial.mesh : 'off',
      };
      this.canvas = root.querySelector('.hv-gl');
      this.overlay = root.querySelector('.hv-overlay');
    }

    async init() {
      const g = this.grid;
      const [nx, ny, nz] = g.shape;
      const nw = Math.ceil(nz / 32);
      const bytes = await decode(this.meta.words);
      if (bytes.length !== nx * ny * nw * 4) {
        throw new Error(`the page's words hold ${bytes.length} bytes, expected ${nx * ny * nw * 4}`);
      }
      this.words = new Uint32Array(bytes.buffer, bytes.byteOffset, nx * ny * nw);
      this.nw = nw;
      this.pyr = buildPyramid(this.words, nx, ny, nw);
      const lay = this.pyr.layout;
      if (lay.top + 1 > MAX_LEVELS) throw new Error('too many pyramid levels');
      this.meshData = null;
      if (this.meta.mesh) {
        const v = await decode(this.meta.mesh.vertices);
        const f = await decode(this.meta.mesh.faces);
        this.meshData = {
          vertices: new Float32Array(v.buffer, v.byteOffset, v.length / 4),
          faces: new Uint32Array(f.buffer, f.byteOffset, f.length / 4),
        };
      }
      this.initGL();
      this.buildUI();
      this.bindInput();
      this.applyLevel();
      this.resize();
      if (this.meta.fit) {
        // the default camera, framed for this canvas's aspect (meta.camera was framed for a square)
        this.homeCamera = Object.assign({}, this.meta.camera);
        this.homeCamera.distance = fitDistance(this.homeCamera, this.meta.fit[0], this.meta.fit[1],
          this.canvas.width / this.canvas.height);
        this.state.camera = Object.assign({}, this.homeCamera);
      } else {
        this.homeCamera = Object.assign({}, this.meta.camera);
      }
      this.render();
      // a new frame only when the canvas's size really changed
      const onResize = () => {
        const size = this.canvas.clientWidth + 'x' + this.canvas.clientHeight;
        if (size !== this.cssSize) {
          this.cssSize = size;
          this.requestRender();
        }
      };
      this.cssSize = this.canvas.clientWidth + 'x' + this.canvas.clientHeight;
      if (typeof ResizeObserver === 'function') new ResizeObserver(onResize).observe(this.root);
      window.addEventListener('resize', onResize);
    }

    initGL() {
      const gl = this.canvas.getContext('webgl2', {
        antialias: false, alpha: false, depth: true, preserveDrawingBuffer: false,
        powerPreference: 'high-performance',
      });
      if (!gl) throw new Error('this browser has no WebGL2; the viewer needs it');
      this.gl = gl;
      const g = this.grid;
      const [nx, ny] = g.shape;
      const lay = this.pyr.layout;
      const max3d = gl.getParameter(gl.MAX_3D_TEXTURE_SIZE);
      this.max3d = max3d;
      const dims = [this.nw, ny, nx, lay.height, lay.depth];
      if (Math.max.apply(null, dims) > max3d) {
        throw new Error(`this GPU's 3D textures hold at most ${max3d} texels a side, but this grid ` +
          `needs ${Math.max.apply(null, dims)}; write the page with max_texture_size=${max3d}`);
      }
      gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
      gl.activeTexture(gl.TEXTURE0);
      this.texWords = texture3d(gl, this.nw, ny, nx, this.words);
      gl.activeTexture(gl.TEXTURE1);
      this.texPyramid = texture3d(gl, this.nw, lay.height, lay.depth, this.pyr.atlas);
      this.textureBytes = 4 * this.nw * (nx * ny + lay.height * lay.depth);
      const head = `#version 300 es\n#define MAX_LEVELS ${MAX_LEVELS}\n`;
      const vs = head + this.shaders['fullscreen.vert.glsl'];
      const body = this.shaders['traverse.glsl'] + '\n' + this.shaders['voxels.frag.glsl'];
      this.progColor = program(gl, vs, head + body);
      this.progIndex = program(gl, vs, head + '#define HIVOX_INDEX 1\n' + body);
      this.vao = gl.createVertexArray();
      if (this.meshData) this.initMesh(head);
      this.timerExt = gl.getExtension('EXT_disjoint_timer_query_webgl2');
      this.pickFbo = this.integerTarget(1, 1);
      this.canvas.addEventListener('webglcontextlost', (e) => {
        e.preventDefault();
        this.fail(new Error('the WebGL context was lost (GPU reset or out of memory); reload the page'));
      });
    }

    initMesh(head) {
      const gl = this.gl;
      this.progMesh = program(gl, head + this.shaders['mesh.vert.glsl'], head + this.shaders['mesh.frag.glsl']);
      this.meshVao = gl.createVertexArray();
      gl.bindVertexArray(this.meshVao);
      const vb = gl.createBuffer();
      gl.bindBuffer(gl.ARRAY_BUFFER, vb);
      gl.bufferData(gl.ARRAY_BUFFER, this.meshData.vertices, gl.STATIC_DRAW);
      const loc = gl.getAttribLocation(this.progMesh, 'aPosition');
      gl.enableVertexAttribArray(loc);
      gl.vertexAttribPointer(loc, 3, gl.FLOAT, false, 0, 0);
      const ib = gl.createBuffer();
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, ib);
      gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, this.meshData.faces, gl.STATIC_DRAW);
      gl.bindVertexArray(null);
    }

    // an RGBA32UI framebuffer for the index output (pick, read-back)
    integerTarget(w, h) {
      const gl = this.gl;
      const tex = gl.createTexture();
      gl.bindTexture(gl.TEXTURE_2D, tex);
      gl.texStorage2D(gl.TEXTURE_2D, 1, gl.RGBA32UI, w, h);
      const fbo = gl.createFramebuffer();
      gl.bindFramebuffer(gl.FRAMEBUFFER, fbo);
      gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, tex, 0);
      if (gl.checkFramebufferStatus(gl.FRAMEBUFFER) !== gl.FRAMEBUFFER_COMPLETE) {
        throw new Error('RGBA32UI framebuffer incomplete');
      }
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      return { fbo, tex, w, h };
    }

    // ---------------------------------------------------- level and box
    maxLevel() {
      return this.pyr.layout.top;        // octree levels are shown up to the xy pyramid's top
    }

    applyLevel() {
      const j = Math.max(0, Math.min(this.state.level, this.maxLevel()));
      this.state.level = j;
      const zc = this.state.pyramid === 'octree' ? (1 << j) : 1;
      const nz = this.grid.shape[2];
      const key = this.state.pyramid + j;
      this.cellCounts = this.cellCounts || {};
      if (!(key in this.cellCounts)) {
        this.cellCounts[key] = j === 0 ? this.meta.grid.count : countCells(this.pyr.levels[j], this.nw, nz, zc);
      }
      this.levelInfo = { j, zc, shift: Math.log2(zc), ncz: Math.ceil(nz / zc), count: this.cellCounts[key] };
      this.updateLabels();
      this.requestRender();
    }

    // the walk's box in grid units: the displayed level's box, cut by the
    // clipping planes.  A clipping plane at integer x0 is moved by
    // CLIP_NUDGE into the kept side, so rays start strictly inside voxel x0
    // (the closed-start rule would otherwise pick the clipped voxel behind it).
    boxFor() {
      const { j, zc, ncz } = this.levelInfo;
      const sh = this.pyr.layout.shapes[j];
      const full = [sh[0] * (1 << j), sh[1] * (1 << j), ncz * zc];
      const n = this.grid.shape;
      const lo = [0, 0, 0];
      const hi = full.slice();
      const cutLo = [0, 0, 0];
      const cutHi = [0, 0, 0];
      for (let a = 0; a < 3; a++) {
        const cl = this.state.clip.lo[a];
        const ch = this.state.clip.hi[a];
        if (cl > 0) { lo[a] = cl + CLIP_NUDGE; cutLo[a] = 1; }
        if (ch < n[a]) { hi[a] = ch - CLIP_NUDGE; cutHi[a] = 1; }
      }
      return { lo, hi, cutLo, cutHi };
    }

    // ------------------------------------------------------------ render
    requestRender() {
      if (this.renderQueued) return;
      this.renderQueued = true;
      requestAnimationFrame(() => {
        this.renderQueued = false;
        try {
          this.render();
          if (this.hover) this.pick();
        } catch (err) {
          this.fail(err);
        }
      });
    }

    resize() {
      let w;
      let h;
      if (this.fixedSize) {
        [w, h] = this.fixedSize;
      } else {
        const dpr = Math.min(window.devicePixelRatio || 1, 2);
        w = Math.max(1, Math.round(this.canvas.clientWidth * dpr));
        h = Math.max(1, Math.round(this.canvas.clientHeight * dpr));
      }
      for (const c of [this.canvas, this.overlay]) {
        if (c.width !== w || c.height !== h) {
          c.width = w;
          c.height = h;
        }
      }
    }

    uniformsNow(W, H) {
      // rays set directly in grid units (api.setRays, for tests of exact ties)
      if (this.rayOverride) return this.rayOverride;
      return cameraUniforms(this.state.camera, W, H, this.grid);
    }

    setCommon(p, W, H, pixel) {
      const gl = this.gl;
      gl.useProgram(p);
      gl.uniform1i(p.loc('uWords'), 0);
      gl.uniform1i(p.loc('uPyramid'), 1);
      const lay = this.pyr.layout;
      const table = new Int32Array(4 * MAX_LEVELS);
      lay.table.forEach((row, L) => table.set(row, 4 * L));
      gl.uniform4iv(p.loc('uLevel'), table);
      gl.uniform1i(p.loc('uTop'), lay.top);
      const li = this.levelInfo;
      gl.uniform1i(p.loc('uFin'), li.j);
      gl.uniform1i(p.loc('uNz'), this.grid.shape[2]);
      gl.uniform1i(p.loc('uZc'), li.zc);
      gl.uniform1i(p.loc('uZcShift'), li.shift);
      gl.uniform1i(p.loc('uNcz'), li.ncz);
      const [nx, ny] = this.grid.shape;
      gl.uniform1i(p.loc('uMaxIter'), 4 * (nx + ny) + 8 * (lay.top + 1) + 16);
      const box = this.boxFor();
      gl.uniform3fv(p.loc('uBoxLo'), box.lo);
      gl.uniform3fv(p.loc('uBoxHi'), box.hi);
      gl.uniform3fv(p.loc('uCutLo'), box.cutLo);
      gl.uniform3fv(p.loc('uCutHi'), box.cutHi);
      const U = this.uniformsNow(W, H);
      for (const k of ['O0', 'OX', 'OY', 'D0', 'DX', 'DY']) gl.uniform3fv(p.loc('u' + k), U[k]);
      gl.uniform2f(p.loc('uPixel'), pixel[0], pixel[1]);
      return U;
    }

    // headlight toward the eye; key light from above (the world's up axis),
    // a little to the left and in front, so top faces read brighter
    lights() {
      const cam = this.state.camera;
      const { toCam, right } = cameraBasis(cam);
      const up = [0, 0, 0];
      up[AXES[cam.up]] = 1;
      const key = unit(add(add(scale(toCam, 0.45), scale(up, 0.85)), scale(right, -0.35)));
      return { head: toCam, key };
    }

    render() {
      const gl = this.gl;
      this.resize();
      const W = this.canvas.width;
      const H = this.canvas.height;
      const t0 = performance.now();
      let query = null;
      if (this.timerExt && !this.timer) {
        query = gl.createQuery();
        gl.beginQuery(this.timerExt.TIME_ELAPSED_EXT, query);
      }
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      gl.viewport(0, 0, W, H);
      const bg = PALETTE.background;
      gl.clearColor(bg[0], bg[1], bg[2], 1);
      gl.clearDepth(1);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      const st = this.state;
      if (st.mesh !== 'only') {
        const p = this.progColor;
        this.setCommon(p, W, H, [0, 0]);
        const lt = this.lights();
        const pitch = this.grid.pitch;
        gl.uniform3fv(p.loc('uPitch'), pitch);
        gl.uniform3fv(p.loc('uHead'), lt.head);
        gl.uniform3fv(p.loc('uKey'), lt.key);
        gl.uniform3fv(p.loc('uKeyGrid'), [0, 1, 2].map((a) => lt.key[a] / pitch[a]));
        gl.uniform3fv(p.loc('uColor'), PALETTE.color);
        gl.uniform3fv(p.loc('uCutColor'), PALETTE.cut);
        gl.uniform3fv(p.loc('uBackground'), bg);
        gl.uniform1i(p.loc('uShadows'), st.shadows ? 1 : 0);
        gl.uniform1i(p.loc('uEdges'), st.edges ? 1 : 0);
        const box = boxOf(this.meta.source);
        const eye = add(st.camera.target, scale(cameraBasis(st.camera).toCam, st.camera.distance));
        const dc = norm(sub(eye, box.centre));
        gl.uniform2f(p.loc('uDepthRange'), Math.max(dc - 0.5 * box.diag, 0), dc + 0.5 * box.diag);
        gl.disable(gl.DEPTH_TEST);
        gl.bindVertexArray(this.vao);
        gl.drawArrays(gl.TRIANGLES, 0, 3);
      }
      if (st.mesh !== 'off' && this.meshData) this.drawMesh(W, H, st.mesh === 'only' ? 1.0 : 0.55);
      if (query) {
        gl.endQuery(this.timerExt.TIME_ELAPSED_EXT);
        this.timer = query;
      }
      this.pollTimer();
      this.cpuFrameMs = performance.now() - t0;
      this.frames += 1;
      this.drawOverlay(W, H);
      this.updateStats();
    }

    pollTimer() {
      const gl = this.gl;
      if (!this.timer) return;
      const ok = gl.getQueryParameter(this.timer, gl.QUERY_RESULT_AVAILABLE);
      const disjoint = gl.getParameter(this.timerExt.GPU_DISJOINT_EXT);
      if (ok || disjoint) {
        if (ok && !disjoint) this.lastFrameMs = gl.getQueryParameter(this.timer, gl.QUERY_RESULT) / 1e6;
        gl.deleteQuery(this.timer);
        this.timer = null;
      } else {
        setTimeout(() => { this.pollTimer(); this.updateStats(); }, 50);
      }
    }

    // grid units -> clip space for the mesh pass: the same camera as the
    // rays (world view-projection times the grid-to-world placement)
    meshMatrix(W, H) {
      const cam = this.state.camera;
      const { toCam, view, right, sup } = cameraBasis(cam);
      const box = boxOf(this.meta.source);
      const th = Math.tan(rad(cam.fov) * 0.5);
      const reach = norm(sub(cam.target, box.centre)) + box.diag;
      let eye;
      let near;
      let far;
      let P;
      if (cam.projection === 'perspective') {
        eye = add(cam.target, scale(toCam, cam.distance));
        near = Math.max(cam.distance - reach, cam.distance * 1e-3);
        far = cam.distance + reach;
        const f = 1 / th;
        P = [f * H / W, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) / (near - far), -1, 0, 0, 2 * far * near / (near - far), 0];
      } else {
        const back = cam.distance + reach;
        eye = add(cam.target, scale(toCam, back));
        near = 0;
        far = back + reach;
        const half = cam.distance * th;
        P = [H / (W * half), 0, 0, 0, 0, 1 / half, 0, 0, 0, 0, -2 / (far - near), 0, 0, 0, -(far + near) / (far - near), 1];
      }
      const z = scale(view, -1);
      const V = [right[0], sup[0], z[0], 0, right[1], sup[1], z[1], 0, right[2], sup[2], z[2], 0,
        -dot(right, eye), -dot(sup, eye), -dot(z, eye), 1];
      const g = this.grid;
      const M = [g.pitch[0], 0, 0, 0, 0, g.pitch[1], 0, 0, 0, 0, g.pitch[2], 0, g.origin[0], g.origin[1], g.origin[2], 1];
      return new Float32Array(mul4(P, mul4(V, M)));
    }

    drawMesh(W, H, alpha) {
      const gl = this.gl;
      const p = this.progMesh;
      gl.useProgram(p);
      gl.uniformMatrix4fv(p.loc('uViewProj'), false, this.meshMatrix(W, H));
      const lt = this.lights();
      gl.uniform3fv(p.loc('uPitch'), this.grid.pitch);
      gl.uniform3fv(p.loc('uHead'), lt.head);
      gl.uniform3fv(p.loc('uKey'), lt.key);
      gl.uniform3fv(p.loc('uMeshColor'), PALETTE.mesh);
      gl.uniform1f(p.loc('uAlpha'), alpha);
      const box = this.boxFor();
      gl.uniform3fv(p.loc('uClipLo'), box.lo.map((v, a) => (box.cutLo[a] ? v : -1e30)));
      gl.uniform3fv(p.loc('uClipHi'), box.hi.map((v, a) => (box.cutHi[a] ? v : 1e30)));
      gl.enable(gl.DEPTH_TEST);
      gl.depthFunc(gl.LESS);
      if (alpha < 1) {
        gl.enable(gl.BLEND);
        gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA);
      }
      gl.bindVertexArray(this.meshVao);
      gl.drawElements(gl.TRIANGLES, this.meshData.faces.length, gl.UNSIGNED_INT, 0);
      gl.bindVertexArray(null);
      gl.disable(gl.BLEND);
      gl.disable(gl.DEPTH_TEST);
    }

    // the hit cell per pixel as integers (HIVOX_INDEX): (flags, I, J, K),
    // rows bottom-up as WebGL reads them
    indexPass(W, H, pixel) {
      const gl = this.gl;
      let target = pixel ? this.pickFbo : this.readFbo;
      if (!pixel && (!target || target.w !== W || target.h !== H)) {
        if (target) {
          gl.deleteFramebuffer(target.fbo);
          gl.deleteTexture(target.tex);
        }
        target = this.readFbo = this.integerTarget(W, H);
      }
      gl.bindFramebuffer(gl.FRAMEBUFFER, target.fbo);
      gl.viewport(0, 0, target.w, target.h);
      gl.clearBufferuiv(gl.COLOR, 0, new Uint32Array(4));
      this.setCommon(this.progIndex, W, H, pixel || [0, 0]);
      gl.disable(gl.DEPTH_TEST);
      gl.bindVertexArray(this.vao);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
      const out = new Uint32Array(4 * target.w * target.h);
      gl.readPixels(0, 0, target.w, target.h, gl.RGBA_INTEGER, gl.UNSIGNED_INT, out);
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      return out;
    }

    // ------------------------------------------------------------- pick
    pick() {
      const hv = this.hover;
      if (!hv) return;
      const W = this.canvas.width;
      const H = this.canvas.height;
      const fx = Math.floor(hv.x);
      const fy = Math.floor(H - hv.y);
      if (fx < 0 || fy < 0 || fx >= W || fy >= H) return;
      const v = this.indexPass(W, H, [fx, fy]);
      this.showReadout(v, fx + 0.5, fy + 0.5, W, H);
    }

    showReadout(v, fx, fy, W, H) {
      const el = this.ui.readout;
      if (!(v[0] & 1)) {
        el.textContent = (v[0] & 0x80000000) ? 'walk stopped at its iteration cap' : '';
        return;
      }
      const li = this.levelInfo;
      const axis = ((v[0] >> 1) & 3) - 1;
      const cell = [v[1], v[2], v[3]];
      const size = [1 << li.j, 1 << li.j, li.zc];
      const g = this.grid;
      const U = this.uniformsNow(W, H);
      const o = [0, 1, 2].map((a) => U.O0[a] + fx * U.OX[a] + fy * U.OY[a]);
      const d = [0, 1, 2].map((a) => U.D0[a] + fx * U.DX[a] + fy * U.DY[a]);
      let text;
      const src = this.meta.level;
      if (li.j === 0 && src === 0) {
        text = `voxel (${cell.join(', ')})`;
      } else {
        const name = this.state.pyramid === 'octree' ? `octree level ${src + li.j}` :
          (src ? `xy-mip level ${li.j} of octree level ${src}` : `xy-mip level ${li.j}`);
        text = `cell (${cell.join(', ')}) of ${name}`;
      }
      if (axis >= 0) {
        const plane = (cell[axis] + ((v[0] & 16) ? 1 : 0)) * size[axis];
        const t = (plane - o[axis]) / d[axis];
        const p = [0, 1, 2].map((a) => g.origin[a] + (o[a] + t * d[a]) * g.pitch[a]);
        text += ` · world (${p.map(fmtNum).join(', ')})`;
        if (v[0] & 8) text += ' · cut';
      }
      el.textContent = text;
    }

    // ---------------------------------------------------------- overlay
    project(p, W, H) {
      const cam = this.state.camera;
      const { toCam, view, right, sup } = cameraBasis(cam);
      const th = Math.tan(rad(cam.fov) * 0.5);
      if (cam.projection === 'perspective') {
        const eye = add(cam.target, scale(toCam, cam.distance));
        const v = sub(p, eye);
        const z = dot(v, view);
        return { x: W / 2 + dot(v, right) / (z * th) * H / 2, y: H / 2 - dot(v, sup) / (z * th) * H / 2, z };
      }
      const half = cam.distance * th;
      const v = sub(p, cam.target);
      return { x: W / 2 + dot(v, right) / half * H / 2, y: H / 2 - dot(v, sup) / half * H / 2, z: 1 };
    }

    // a world segment, clipped to the space in front of the eye
    segment(ctx, a, b, W, H) {
      const near = this.state.camera.distance * 1e-3;
      let pa = this.project(a, W, H);
      let pb = this.project(b, W, H);
      if (pa.z < near && pb.z < near) return false;
      if (pa.z < near || pb.z < near) {
        const t = (near - pa.z) / (pb.z - pa.z);
        const m = add(a, scale(sub(b, a), t));
        if (pa.z < near) pa = this.project(add(m, scale(sub(b, a), 1e-6)), W, H);
        else pb = this.project(add(m, scale(sub(a, b), 1e-6)), W, H);
      }
      ctx.moveTo(pa.x, pa.y);
      ctx.lineTo(pb.x, pb.y);
      return true;
    }

    drawOverlay(W, H) {
      const ctx = this.overlay.getContext('2d');
      ctx.clearRect(0, 0, W, H);
      const st = this.state;
      if (!st.box && !st.axes) return;
      const dpr = this.fixedSize ? 1 : Math.min(window.devicePixelRatio || 1, 2);
      const src = this.meta.source;
      const b = boxOf(src);
      const lo = b.lo;
      const hi = b.hi;
      const corner = (i, j, k) => [i ? hi[0] : lo[0], j ? hi[1] : lo[1], k ? hi[2] : lo[2]];
      if (st.box) {
        ctx.strokeStyle = 'rgba(210, 218, 232, 0.45)';
        ctx.lineWidth = dpr;
        ctx.beginPath();
        for (let a = 0; a < 3; a++) {
          for (let u = 0; u < 2; u++) {
            for (let v = 0; v < 2; v++) {
              const c0 = [0, 0, 0];
              c0[(a + 1) % 3] = u;
              c0[(a + 2) % 3] = v;
              const c1 = c0.slice();
              c1[a] = 1;
              if (st.axes && u === 0 && v === 0) continue;   // drawn as an axis
              this.segment(ctx, corner(...c0), corner(...c1), W, H);
            }
          }
        }
        ctx.stroke();
        const box = this.boxFor();
        if (box.cutLo.some(Boolean) || box.cutHi.some(Boolean)) {
          // the kept part: the clip range (cells of the grid shown) in world units, within the grid box
          const g = this.grid;
          const clo = [0, 1, 2].map((a) => Math.max(g.origin[a] + st.clip.lo[a] * g.pitch[a], lo[a]));
          const chi = [0, 1, 2].map((a) => Math.min(g.origin[a] + st.clip.hi[a] * g.pitch[a], hi[a]));
          ctx.strokeStyle = 'rgba(250, 160, 85, 0.8)';
          ctx.setLineDash([4 * dpr, 4 * dpr]);
          ctx.beginPath();
          for (let a = 0; a < 3; a++) {
            for (let u = 0; u < 2; u++) {
              for (let v = 0; v < 2; v++) {
                const p0 = [0, 0, 0];
                const p1 = [0, 0, 0];
                for (const q of [p0, p1]) {
                  q[(a + 1) % 3] = u ? chi[(a + 1) % 3] : clo[(a + 1) % 3];
                  q[(a + 2) % 3] = v ? chi[(a + 2) % 3] : clo[(a + 2) % 3];
                }
                p0[a] = clo[a];
                p1[a] = chi[a];
                this.segment(ctx, p0, p1, W, H);
              }
            }
          }
          ctx.stroke();
          ctx.setLineDash([]);
        }
      }
      if (st.axes) {
        const colors = ['#ff6b6b', '#5fd38d', '#6aa8ff'];
        ctx.font = `${11 * dpr}px system-ui, -apple-system, "Segoe UI", sans-serif`;
        ctx.textBaseline = 'middle';
        ctx.textAlign = 'center';
        const centre2 = this.project(b.centre, W, H);
        for (let a = 0; a < 3; a++) {
          const e = [0, 0, 0];
          e[a] = 1;
          const end = corner(...e);
          ctx.strokeStyle = colors[a];
          ctx.lineWidth = 2 * dpr;
          ctx.beginPath();
          if (!this.segment(ctx, lo, end, W, H)) continue;
          ctx.stroke();
          // ticks at round world coordinates along the axis
          const span = hi[a] - lo[a];
          const step = niceStep(span / 4);
          ctx.fillStyle = colors[a];
          ctx.lineWidth = dpr;
          const first = Math.ceil(lo[a] / step - 1e-9) * step;
          for (let v = first; v <= hi[a] + 1e-9 * step; v += step) {
            const p = lo.slice();
            p[a] = v;
            const s = this.project(p, W, H);
            if (s.z <= 0) continue;
            // label placed away from the box's centre on screen
            let dx = s.x - centre2.x;
            let dy = s.y - centre2.y;
            const len = Math.hypot(dx, dy) || 1;
            dx /= len;
            dy /= len;
            ctx.beginPath();
            ctx.moveTo(s.x, s.y);
            ctx.lineTo(s.x + 5 * dpr * dx, s.y + 5 * dpr * dy);
            ctx.stroke();
            ctx.fillText(fmtNum(Math.abs(v) < 1e-12 * step ? 0 : v), s.x + 17 * dpr * dx, s.y + 12 * dpr * dy);
          }
          const s = this.project(end, W, H);
          if (s.z > 0) {
            ctx.font = `bold ${12 * dpr}px system-ui, -apple-system, "Segoe UI", sans-serif`;
            let dx = s.x - centre2.x;
            let dy = s.y - centre2.y;
            const len = Math.hypot(dx, dy) || 1;
            ctx.fillText('xyz'[a], s.x + 30 * dpr * dx / len, s.y + 30 * dpr * dy / len);
            ctx.font = `${11 * dpr}px system-ui, -apple-system, "Segoe UI", sans-serif`;
          }
        }
      }
    }

    // -------------------------------------------------------------- UI
    buildUI() {
      const root = this.root;
      const el = (tag, cls, text) => {
        const e = document.createElement(tag);
        if (cls) e.className = cls;
        if (text !== undefined) e.textContent = text;
        return e;
      };
      const ui = {};
      ui.info = root.querySelector('.hv-info');
      ui.notice = root.querySelector('.hv-notice');
      ui.readout = root.querySelector('.hv-readout');
      ui.stats = root.querySelector('.hv-stats');
      const panel = root.querySelector('.hv-panel');
      const row = (label) => {
        const r = el('div', 'hv-row');
        r.appendChild(el('span', 'hv-label', label));
        panel.appendChild(r);
        return r;
      };
      // hierarchy level
      const lr = row('level');
      ui.pyramid = el('select', 'hv-select');
      for (const [v, t] of [['octree', 'octree'], ['xy', 'xy-mip']]) {
        const o = el('option', '', t);
        o.value = v;
        ui.pyramid.appendChild(o);
      }
      ui.pyramid.value = this.state.pyramid;
      ui.pyramid.title = 'octree: cubes of 2^k voxels; xy-mip: the paper\'s columns of 2^k x 2^k voxels, full z';
      lr.appendChild(ui.pyramid);
      ui.level = el('input', 'hv-range');
      ui.level.type = 'range';
      ui.level.min = 0;
      ui.level.max = this.maxLevel();
      ui.level.step = 1;
      ui.level.value = this.state.level;
      lr.appendChild(ui.level);
      ui.levelValue = el('span', 'hv-value', '');
      lr.appendChild(ui.levelValue);
      ui.pyramid.addEventListener('change', () => { this.state.pyramid = ui.pyramid.value; this.applyLevel(); });
      ui.level.addEventListener('input', () => { this.state.level = Number(ui.level.value); this.applyLevel(); });
      // clipping planes
      ui.clip = [];
      const n = this.grid.shape;
      for (let a = 0; a < 3; a++) {
        const r = row('xyz'[a] + ' cut');
        const flip = el('button', 'hv-flip', '≤');
        flip.title = 'keep the voxels below (≤) or above (≥) the plane';
        const s = el('input', 'hv-range');
        s.type = 'range';
        s.min = 0;
        s.max = n[a];
        s.step = 1;
        s.value = n[a];
        const val = el('span', 'hv-value', 'off');
        r.appendChild(flip);
        r.appendChild(s);
        r.appendChild(val);
        const c = { above: false, slider: s, value: val, flip };
        ui.clip.push(c);
        const apply = () => {
          const v = Number(s.value);
          if (c.above) {
            this.state.clip.lo[a] = v;
            this.state.clip.hi[a] = n[a];
          } else {
            this.state.clip.lo[a] = 0;
            this.state.clip.hi[a] = v;
          }
          this.updateLabels();
          this.requestRender();
        };
        flip.addEventListener('click', () => {
          c.above = !c.above;
          flip.textContent = c.above ? '≥' : '≤';
          s.value = c.above ? (Number(s.value) === n[a] ? 0 : s.value) : (Number(s.value) === 0 ? n[a] : s.value);
          apply();
        });
        s.addEventListener('input', apply);
      }
      // toggles
      const tr = el('div', 'hv-row hv-toggles');
      panel.appendChild(tr);
      const toggle = (label, key, title) => {
        const lab = el('label', 'hv-check');
        const cb = el('input');
        cb.type = 'checkbox';
        cb.checked = this.state[key];
        lab.title = title;
        lab.appendChild(cb);
        lab.appendChild(document.createTextNode(label));
        tr.appendChild(lab);
        cb.addEventListener('change', () => { this.state[key] = cb.checked; this.requestRender(); });
        ui[key] = cb;
      };
      toggle('shadows', 'shadows', 'the key light\'s hard shadow, one more walk per pixel');
      toggle('edges', 'edges', 'dark cell edges once a cell spans several pixels');
      toggle('box', 'box', 'the grid\'s bounds');
      toggle('axes', 'axes', 'axes with the grid\'s world coordinates');
      const ortho = el('label', 'hv-check');
      ui.ortho = el('input');
      ui.ortho.type = 'checkbox';
      ui.ortho.checked = this.state.camera.projection === 'orthographic';
      ortho.appendChild(ui.ortho);
      ortho.appendChild(document.createTextNode('ortho'));
      ortho.title = 'orthographic projection';
      tr.appendChild(ortho);
      ui.ortho.addEventListener('change', () => {
        this.state.camera.projection = ui.ortho.checked ? 'orthographic' : 'perspective';
        this.requestRender();
      });
      if (this.meshData) {
        const mr = row('mesh');
        ui.mesh = el('select', 'hv-select');
        for (const [v, t] of [['off', 'voxels'], ['both', 'voxels + triangles'], ['only', 'triangles']]) {
          const o = el('option', '', t);
          o.value = v;
          ui.mesh.appendChild(o);
        }
        ui.mesh.value = this.state.mesh;
        mr.appendChild(ui.mesh);
        ui.mesh.addEventListener('change', () => { this.state.mesh = ui.mesh.value; this.requestRender(); });
      }
      const br = el('div', 'hv-row hv-buttons');
      panel.appendChild(br);
      const reset = el('button', 'hv-button', 'reset view');
      reset.addEventListener('click', () => this.setCamera(this.homeCamera));
      br.appendChild(reset);
      const shot = el('button', 'hv-button', 'screenshot');
      shot.title = 'save the view as a PNG';
      shot.addEventListener('click', () => this.screenshot());
      br.appendChild(shot);
      panel.appendChild(el('div', 'hv-hint', 'drag: orbit · right-drag or shift-drag: pan · wheel or pinch: zoom'));
      this.ui = ui;
      // what is shown, in a corner
      const m = this.meta;
      const s = m.source;
      ui.info.innerHTML = '';
      ui.info.appendChild(el('div', 'hv-title', m.title));
      ui.info.appendChild(el('div', '', `${s.shape.join(' × ')} voxels · ${fmtInt(s.count)} set`));
      ui.info.appendChild(el('div', 'hv-dim', `pitch ${s.pitch.map(fmtNum).join(' × ')} · origin (${s.origin.map(fmtNum).join(', ')})`));
      ui.levelLine = el('div', 'hv-level', '');
      ui.info.appendChild(ui.levelLine);
      if (m.notice) {
        // the level the budget chose, named inside the info box (never silently)
        ui.info.appendChild(ui.notice);
        ui.notice.hidden = false;
        ui.notice.textContent = m.notice;
      }
    }

    updateLabels() {
      if (!this.ui) return;
      const li = this.levelInfo;
      const m = this.meta;
      const src = m.level;
      const st = this.state;
      let name;
      if (st.pyramid === 'octree') {
        const k = src + li.j;
        name = k === 0 ? 'level 0: the voxels' : `octree level ${k}: cubes of ${1 << k}³ voxels`;
      } else {
        const base = src ? ` of octree level ${src}` : '';
        name = li.j === 0 && !src ? 'level 0: the voxels' :
          `xy-mip level ${li.j}${base}: columns of ${1 << li.j} × ${1 << li.j}${src ? ' cells' : ' voxels'}`;
      }
      const sh = this.pyr.layout.shapes[li.j];
      const cells = `${sh[0]} × ${sh[1]} × ${li.ncz}`;
      this.ui.levelLine.textContent = `showing ${name} · ${cells} cells, ${fmtInt(li.count)} set`;
      this.ui.levelValue.textContent = String(st.pyramid === 'octree' ? src + li.j : li.j);
      this.ui.level.value = li.j;
      const n = this.grid.shape;
      for (let a = 0; a < 3; a++) {
        const c = this.ui.clip[a];
        const lo = st.clip.lo[a];
        const hi = st.clip.hi[a];
        c.value.textContent = lo <= 0 && hi >= n[a] ? 'off' : `${lo}..${hi}`;
      }
    }

    updateStats() {
      if (!this.ui) return;
      const W = this.canvas.width;
      const H = this.canvas.height;
      let t = `${W} × ${H} px`;
      if (this.lastFrameMs !== null) t += ` · GPU ${this.lastFrameMs.toFixed(1)} ms/frame`;
      t += ` · textures ${fmtBytes(this.textureBytes)}`;
      this.ui.stats.textContent = t;
    }

    // --------------------------------------------------------- input
    bindInput() {
      const c = this.overlay;
      c.addEventListener('contextmenu', (e) => e.preventDefault());
      c.addEventListener('pointerdown', (e) => {
        c.setPointerCapture(e.pointerId);
        this.pointers.set(e.pointerId, { x: e.clientX, y: e.clientY, button: e.button, shift: e.shiftKey });
      });
      const end = (e) => {
        this.pointers.delete(e.pointerId);
        this.pinch = null;
      };
      c.addEventListener('pointerup', end);
      c.addEventListener('pointercancel', end);
      c.addEventListener('pointerleave', () => {
        this.hover = null;
        this.ui.readout.textContent = '';
      });
      c.addEventListener('pointermove', (e) => {
        const rect = c.getBoundingClientRect();
        const sx = c.width / Math.max(rect.width, 1);
        const sy = c.height / Math.max(rect.height, 1);
        this.hover = { x: (e.clientX - rect.left) * sx, y: (e.clientY - rect.top) * sy };
        const p = this.pointers.get(e.pointerId);
        if (!p) {
          this.requestPick();
          return;
        }
        const dx = e.clientX - p.x;
        const dy = e.clientY - p.y;
        p.x = e.clientX;
        p.y = e.clientY;
        const cam = this.state.camera;
        if (this.pointers.size >= 2) {
          const pts = Array.from(this.pointers.values());
          const dist = Math.hypot(pts[0].x - pts[1].x, pts[0].y - pts[1].y);
          const mid = [(pts[0].x + pts[1].x) / 2, (pts[0].y + pts[1].y) / 2];
          if (this.pinch) {
            if (dist > 0 && this.pinch.dist > 0) cam.distance *= this.pinch.dist / dist;
            this.pan(mid[0] - this.pinch.mid[0], mid[1] - this.pinch.mid[1], rect.height);
          }
          this.pinch = { dist, mid };
        } else if (p.button === 2 || p.button === 1 || p.shift || e.shiftKey) {
          this.pan(dx, dy, rect.height);
        } else {
          cam.azimuth -= dx * 0.4;
          cam.elevation = Math.max(-89.9, Math.min(89.9, cam.elevation + dy * 0.4));
        }
        this.requestRender();
      });
      c.addEventListener('wheel', (e) => {
        e.preventDefault();
        let dy = e.deltaY * (e.deltaMode === 1 ? 16 : (e.deltaMode === 2 ? 400 : 1));
        const k = e.ctrlKey ? 0.01 : 0.0015;   // ctrlKey: a trackpad pinch
        this.state.camera.distance *= Math.exp(Math.max(-0.5, Math.min(0.5, dy * k)));
        this.requestRender();
      }, { passive: false });
      // Safari's trackpad pinch (other browsers send wheel events with ctrlKey)
      c.addEventListener('gesturestart', (e) => { e.preventDefault(); this.gesture = e.scale || 1; });
      c.addEventListener('gesturechange', (e) => {
        e.preventDefault();
        const s = e.scale || 1;
        if (this.gesture) this.state.camera.distance *= this.gesture / s;
        this.gesture = s;
        this.requestRender();
      });
      c.tabIndex = 0;
      c.addEventListener('keydown', (e) => {
        if (e.key === 'r') this.setCamera(this.homeCamera);
      });
    }

    pan(dx, dy, cssHeight) {
      const cam = this.state.camera;
      const { right, sup } = cameraBasis(cam);
      const perPx = 2 * cam.distance * Math.tan(rad(cam.fov) * 0.5) / Math.max(cssHeight, 1);
      cam.target = add(cam.target, add(scale(right, -dx * perPx), scale(sup, dy * perPx)));
    }

    requestPick() {
      if (this.pickQueued) return;
      this.pickQueued = true;
      requestAnimationFrame(() => {
        this.pickQueued = false;
        try {
          this.pick();
        } catch (err) {
          this.fail(err);
        }
      });
    }

    setCamera(cam) {
      this.state.camera = Object.assign({}, this.state.camera, cam);
      if (this.ui) this.ui.ortho.checked = this.state.camera.projection === 'orthographic';
      this.requestRender();
    }

    screenshot() {
      this.render();                       // the drawing buffer is valid until this task ends
      const W = this.canvas.width;
      const H = this.canvas.height;
      const c = document.createElement('canvas');
      c.width = W;
      c.height = H;
      const ctx = c.getContext('2d');
      ctx.drawImage(this.canvas, 0, 0);
      ctx.drawImage(this.overlay, 0, 0);
      const s = this.meta.source;
      ctx.fillStyle = 'rgba(230, 235, 245, 0.9)';
      ctx.font = '13px system-ui, sans-serif';
      ctx.fillText(`${this.meta.title} · ${s.shape.join('×')} · ${this.ui.levelLine.textContent}`, 10, H - 12);
      const a = document.createElement('a');
      a.download = (this.meta.title || 'hivox').replace(/[^A-Za-z0-9._-]+/g, '_') + '.png';
      a.href = c.toDataURL('image/png');
      document.body.appendChild(a);
      a.click();
      a.remove();
      return a.href;
    }

    fail(err) {
      const msg = err && err.message ? err.message : String(err);
      this.errors.push(msg);
      const box = this.root.querySelector('.hv-error');
      box.hidden = false;
      box.textContent = 'hivox viewer: ' + msg;
      console.error('hivox viewer: ' + msg);
    }
  }

  function mul4(a, b) {                  // column-major 4x4 product a * b
    const out = new Array(16).fill(0);
    for (let c = 0; c < 4; c++) {
      for (let r = 0; r < 4; r++) {
        let s = 0;
        for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
        out[c * 4 + r] = s;
      }
    }
    return out;
  }

  function niceStep(raw) {
    if (!(raw > 0)) return 1;
    const p = Math.pow(10, Math.floor(Math.log10(raw)));
    const m = raw / p;
    return (m < 1.5 ? 1 : m < 3.5 ? 2 : m < 7.5 ? 5 : 10) * p;
  }

  // ------------------------------------------------------------------ API
  const root = document.getElementById('hivox');
  const meta = JSON.parse(document.getElementById('hivox-meta').textContent);
  meta.words = { encoding: meta.words.encoding, data: document.getElementById('hivox-words').textContent };
  if (meta.mesh) {
    meta.mesh.vertices.data = document.getElementById('hivox-mesh-vertices').textContent;
    meta.mesh.faces.data = document.getElementById('hivox-mesh-faces').textContent;
  }
  const shaders = JSON.parse(document.getElementById('hivox-shaders').textContent);
  const viewer = new Viewer(root, meta, shaders);

  const api = {
    ready: false,
    get frames() { return viewer.frames; },
    get errors() { return viewer.errors.slice(); },
    meta,
    info() {
      return {
        level: meta.level, pyramid: viewer.state.pyramid, shownLevel: viewer.levelInfo ? viewer.levelInfo.j : null,
        textureBytes: viewer.textureBytes, max3d: viewer.max3d, top: viewer.pyr ? viewer.pyr.layout.top : null,
        width: viewer.canvas.width, height: viewer.canvas.height, levelLine: viewer.ui ? viewer.ui.levelLine.textContent : '',
        notice: viewer.ui && !viewer.ui.notice.hidden ? viewer.ui.notice.textContent : '',
        count: viewer.levelInfo ? viewer.levelInfo.count : null,
        renderer: viewer.gl ? viewer.gl.getParameter(viewer.gl.RENDERER) : null,
        background: PALETTE.background,
      };
    },
    getCamera() { return Object.assign({}, viewer.state.camera); },
    fitDistance(cam, lo, hi, aspect) { return fitDistance(cam, lo, hi, aspect); },
    setCamera(cam) { viewer.setCamera(cam); viewer.render(); },
    // the grid-unit ray vectors of the camera model, float64, for W x H
    cameraUniforms(W, H) {
      return viewer.uniformsNow(W || viewer.canvas.width, H || viewer.canvas.height);
    },
    setCanvasSize(W, H) { viewer.fixedSize = [W, H]; viewer.render(); },
    // grid-unit ray vectors {O0, OX, OY, D0, DX, DY} used instead of the
    // camera's (null: the camera again); lets a test cast rays exactly on
    // faces, edges and corners
    setRays(rays) { viewer.rayOverride = rays; viewer.render(); },
    setLevel(level, pyramid) {
      if (pyramid) { viewer.state.pyramid = pyramid; viewer.ui.pyramid.value = pyramid; }
      viewer.state.level = level;
      viewer.applyLevel();
      viewer.render();
    },
    setClip(lo, hi) {
      viewer.state.clip = { lo: lo.slice(), hi: hi.slice() };
      viewer.updateLabels();
      viewer.render();
    },
    setOptions(opts) {
      for (const k of Object.keys(opts)) {
        viewer.state[k] = opts[k];
        const control = viewer.ui[k];
        if (control && control.type === 'checkbox') control.checked = !!opts[k];
        else if (control && control.tagName === 'SELECT') control.value = opts[k];
      }
      viewer.render();
    },
    render() { viewer.render(); return viewer.frames; },
    // the debug read-back: per pixel (flags, I, J, K) as base64 of
    // little-endian uint32, rows bottom-up; flags bit 0 = hit
    readIndex() {
      const W = viewer.canvas.width;
      const H = viewer.canvas.height;
      const v = viewer.indexPass(W, H, null);
      return { width: W, height: H, data: bytesToBase64(new Uint8Array(v.buffer)) };
    },
    // the shaded picture as RGBA bytes (base64), rows bottom-up
    readColor() {
      viewer.render();
      const gl = viewer.gl;
      const W = viewer.canvas.width;
      const H = viewer.canvas.height;
      const out = new Uint8Array(4 * W * H);
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      gl.readPixels(0, 0, W, H, gl.RGBA, gl.UNSIGNED_BYTE, out);
      return { width: W, height: H, data: bytesToBase64(out), background: PALETTE.background };
    },
    // the pointer readout at canvas pixel (x, y), y down as in the page
    hoverAt(x, y) { viewer.hover = { x, y }; viewer.pick(); return viewer.ui.readout.textContent; },
    // the benchmark hook (bench/bench_viewer.py): the ms of each of n
    // frames, as an array.  A frame is one render() (the walk and the
    // overlay) and a readPixels of one pixel, which returns only once the GPU
    // has finished it, so each time is a whole frame, not a queued command
    // list.  Before each frame the camera turns by `step` degrees of azimuth
    // (default 1), so no two frames see the same view; it is left turned by
    // n * step, and a later call goes on from there.  The presentation to the
    // screen (compositing) is not part of it.  For measurements, not the page.
    benchmark(n, step) {
      if (!(Number.isInteger(n) && n >= 1)) throw new Error('benchmark: `n` must be a positive integer, got ' + n);
      const turn = step === undefined ? 1.0 : step;
      const gl = viewer.gl;
      const px = new Uint8Array(4);
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);     // nothing queued before the first
      const times = [];
      for (let i = 0; i < n; i++) {
        const t0 = performance.now();
        viewer.state.camera.azimuth += turn;
        viewer.render();
        gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
        times.push(performance.now() - t0);
      }
      return times;
    },
    screenshot() { return viewer.screenshot(); },
  };
  window.hivoxViewer = api;
  viewer.init().then(() => { api.ready = true; root.dataset.ready = '1'; }, (err) => viewer.fail(err));
})();
