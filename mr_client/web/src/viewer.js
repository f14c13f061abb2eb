// limrsf WebXR viewer: the headset mesh (GLB, Y-up) over a WebSocket, shown semi-transparent with the blind-spot
// highlight, grabbed, moved and rotated in an XR session (immersive-ar, else immersive-vr).
//
// Wire format (mr_client/web.py): after the socket opens the server sends {"type": "config", ...} (text), then for
// every mesh version {"type": "mesh", "version": N, ...} (text) followed by the GLB itself (binary), and the newest
// string of each side topic as {"type": "text", "topic": T, "data": ...}: the live loop's blind regions (JSON with
// "regions", limrsf.live.guidance) are listed under the status line and marked in the scene.
// Bundled with three.js into ../viewer.bundle.js at build time (README.md): nothing is fetched from a CDN.

import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { XRButton } from 'three/addons/webxr/XRButton.js';

// What the page has received, for people (the status line) and for tests (window.limrsfViewer).
const state = { status: 'starting', meshes: 0, version: -1, vertices: 0, triangles: 0, errors: [], config: null,
	regions: [], markers: [] };
window.limrsfViewer = state;

const token = new URLSearchParams(location.search).get('token') || '';
const statusLine = document.getElementById('status');

function setStatus(text) {
	state.status = text;
	if (statusLine) statusLine.textContent = text;
}

function reportError(text) {
	state.errors.push(text);
	console.error(text);
	setStatus(text);
}

// Renderer and scene. WebXR clears to transparent black, which passthrough (Quest) and additive displays (HoloLens 2)
// show as the real world; on a desktop the page clears to dark grey.
const renderer = new THREE.WebGLRenderer({ antialias: true, alpha: true });
renderer.setPixelRatio(window.devicePixelRatio);
renderer.setSize(window.innerWidth, window.innerHeight);
renderer.setClearColor(0x202020, 1);
renderer.xr.enabled = true;
document.body.appendChild(renderer.domElement);
renderer.xr.addEventListener('sessionstart', () => renderer.setClearAlpha(0));
renderer.xr.addEventListener('sessionend', () => renderer.setClearAlpha(1));

const scene = new THREE.Scene();
const camera = new THREE.PerspectiveCamera(60, window.innerWidth / window.innerHeight, 0.05, 500);
camera.position.set(0, 1.6, 3);
const orbit = new OrbitControls(camera, renderer.domElement);
orbit.target.set(0, 1.2, 0);
orbit.update();

// The mesh lives in `holder`: a new mesh version replaces the geometry and keeps the holder's pose, so an alignment
// the user made by hand survives the scan-to-hologram loop.
const holder = new THREE.Group();
scene.add(holder);
let current = null;

document.body.appendChild(XRButton.createButton(renderer, { optionalFeatures: ['hand-tracking'] }));

// Grab, move and rotate: `select` fires for Quest controllers (trigger), Quest hands (pinch) and HoloLens 2 hands
// (air tap). On selectstart the ray from the input source picks the mesh and the holder is re-parented to the
// controller, so it follows the controller's position and orientation; on selectend it goes back to the scene,
// keeping its new world pose. No controller models: the stock ones are downloaded from a CDN.
const raycaster = new THREE.Raycaster();
const rayGeometry = new THREE.BufferGeometry().setFromPoints([new THREE.Vector3(0, 0, 0), new THREE.Vector3(0, 0, -1)]);

for (let i = 0; i < 2; i++) {
	const controller = renderer.xr.getController(i);
	const ray = new THREE.Line(rayGeometry, new THREE.LineBasicMaterial({ color: 0xffffff }));
	ray.scale.z = 5;
	controller.add(ray);
	controller.addEventListener('selectstart', () => {
		if (current === null) return;
		raycaster.setFromXRController(controller);
		if (raycaster.intersectObject(current, true).length > 0) {
			controller.attach(holder);
			controller.userData.holding = true;
		}
	});
	controller.addEventListener('selectend', () => {
		if (controller.userData.holding) {
			scene.attach(holder);
			controller.userData.holding = false;
		}
	});
	scene.add(controller);
}

// The look: unlit vertex colours (a colourised scan carries its own shading), semi-transparent, both sides (a room
// is seen from inside). A GLB whose COLOR_0 has alpha (limrsf's own) keeps its per-vertex alpha, the highlight more
// transparent; one without alpha gets the configured opacity.
function applyLook(root) {
	let vertices = 0;
	let triangles = 0;
	root.traverse((child) => {
		if (!child.isMesh) return;
		const geometry = child.geometry;
		const color = geometry.getAttribute('color');
		const perVertexAlpha = color !== undefined && color.itemSize === 4;
		child.material.dispose();
		child.material = new THREE.MeshBasicMaterial({
			vertexColors: color !== undefined,
			color: color !== undefined ? 0xffffff : 0x9a9a9a,
			transparent: true,
			opacity: perVertexAlpha ? 1.0 : (state.config ? state.config.alpha : 0.7),
			side: THREE.DoubleSide,
		});
		vertices += geometry.getAttribute('position').count;
		triangles += (geometry.index ? geometry.index.count : geometry.getAttribute('position').count) / 3;
	});
	return { vertices, triangles };
}

function disposeMesh(root) {
	root.traverse((child) => {
		if (child.isMesh) {
			child.geometry.dispose();
			child.material.dispose();
		}
	});
}

// First mesh: put the holder so that the mesh is in view (desktop: orbit around its centre; XR: its centre 2 m in
// front of the start pose at eye height). Later meshes keep the holder where the user left it.
function placeFirst(root) {
	const box = new THREE.Box3().setFromObject(root);
	const centre = box.getCenter(new THREE.Vector3());
	const radius = Math.max(box.getSize(new THREE.Vector3()).length() / 2, 0.1);
	holder.position.set(-centre.x, 1.2 - centre.y, -2 - centre.z);
	orbit.target.set(0, 1.2, -2);
	camera.position.set(0, 1.2 + radius * 0.6, -2 + radius * 1.8);
	camera.near = radius / 100;
	camera.far = radius * 20;
	camera.updateProjectionMatrix();
	orbit.update();
}

const loader = new GLTFLoader();
let pending = null; // the "mesh" header whose GLB comes next

function onGlb(buffer) {
	const header = pending;
	pending = null;
	loader.parse(buffer, '', (gltf) => {
		const counts = applyLook(gltf.scene);
		if (current !== null) {
			holder.remove(current);
			disposeMesh(current);
		}
		current = gltf.scene;
		holder.add(current);
		if (state.meshes === 0) placeFirst(current);
		state.meshes += 1;
		state.version = header ? header.version : state.version + 1;
		state.vertices = counts.vertices;
		state.triangles = counts.triangles;
		setStatus(`mesh ${state.version}: ${counts.vertices} vertices, ${counts.triangles} triangles`);
	}, (err) => reportError(`cannot read the mesh (GLB): ${err.message || err}`));
}

// Blind regions: one line each ("2.3 m behind you, left, low (1.2 m²)") and a red marker at each centroid, in the
// holder with the mesh (map frame Z-up -> glTF Y-up: (x, y, z) -> (x, z, -y), as the GLB's vertices), so that
// moving the hologram moves them along.
const regionList = document.getElementById('regions');
const markers = new THREE.Group();
holder.add(markers);
const markerMaterial = new THREE.MeshBasicMaterial({ color: 0xff2020, transparent: true, opacity: 0.8 });

function showRegions(regions) {
	state.regions = regions;
	if (regionList) {
		regionList.replaceChildren(...regions.map((r) => {
			const li = document.createElement('li');
			li.textContent = `${r.text} (${r.area_m2.toFixed(1)} m²)`;
			return li;
		}));
	}
	for (const m of [...markers.children]) {
		markers.remove(m);
		m.geometry.dispose();
	}
	for (const r of regions) {
		const [x, y, z] = r.centroid_map;
		const radius = Math.min(Math.max(Math.sqrt(r.area_m2) / 4, 0.05), 0.5);
		const marker = new THREE.Mesh(new THREE.SphereGeometry(radius, 16, 12), markerMaterial);
		marker.position.set(x, z, -y);
		markers.add(marker);
	}
	state.markers = markers.children.map((m) => m.position.toArray()); // glTF frame, for tests
}

function onText(msg) {
	let data;
	try {
		data = JSON.parse(msg.data);
	} catch {
		return; // a side topic of plain text: nothing to show
	}
	if (data && Array.isArray(data.regions)) showRegions(data.regions);
}

function connect() {
	const scheme = location.protocol === 'https:' ? 'wss' : 'ws';
	const ws = new WebSocket(`${scheme}://${location.host}/ws${token ? `?token=${encodeURIComponent(token)}` : ''}`);
	ws.binaryType = 'arraybuffer';
	setStatus('connecting');
	ws.onmessage = (event) => {
		if (typeof event.data !== 'string') {
			onGlb(event.data);
			return;
		}
		const msg = JSON.parse(event.data);
		if (msg.type === 'config') {
			state.config = msg;
			setStatus('waiting for a mesh');
		} else if (msg.type === 'mesh') {
			pending = msg;
		} else if (msg.type === 'text') {
			onText(msg);
		}
	};
	// A server restart or a dropped Wi-Fi link: try again every 2 s, keeping the mesh on screen meanwhile.
	ws.onclose = () => {
		setStatus(state.meshes > 0 ? `mesh ${state.version} (server gone, reconnecting)` : 'no server, reconnecting');
		setTimeout(connect, 2000);
	};
}

window.addEventListener('resize', () => {
	camera.aspect = window.innerWidth / window.innerHeight;
	camera.updateProjectionMatrix();
	renderer.setSize(window.innerWidth, window.innerHeight);
});

renderer.setAnimationLoop(() => {
	if (!renderer.xr.isPresenting) orbit.update();
	renderer.render(scene, camera);
});

connect();
