"""Tests of the 3D driving scenes: ray caster, textures, road, street layout, rendered sequences
(photometric consistency under the true depth, pose and object motion), files and the CLI."""

from __future__ import annotations

import dataclasses
import json
from collections import defaultdict

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner
from fresh_python import python_stdout
from pycocotools.coco import COCO

from insta_dm.geometry import inverse_warp_with_depth
from vis_annotate import synth
from vis_annotate.cli import main
from vis_annotate.synth.driving.road import Path as RoadPath
from vis_annotate.synth.driving.road import Road, pose_matrix
from vis_annotate.synth.driving.sequence import _BlobPlacement, object_motions
from vis_annotate.synth.driving.street import _EGO, _footprint, _overlap, make_street
from vis_annotate.synth.driving.textures import Texture, TextureAtlas, periodic_noise
from vis_annotate.synth.driving.world import Box, Plane, cast_rays, invert_pose, kitti_intrinsics, project_boxes
from vis_annotate.writers.mots import read_mots

H, W = 128, 416  # half of KITTI's 256 x 832: the scene is the same, rendering 4x faster
FRAMES = 8


@pytest.fixture(scope="module")
def clean() -> synth.DriveSequence:
    """A noise-free dense sequence: exact masks, no sensor noise, plenty of moving objects."""
    cfg = dataclasses.replace(synth.DRIVING_PRESETS["driving-dense"], pixel_noise=0.0, noise=synth.CLEAN.noise)
    return synth.render_drive(cfg, frames=FRAMES, height=H, width=W, seed=3)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> tuple[synth.SynthInfo, list[synth.DriveSequence]]:
    root = tmp_path_factory.mktemp("drive")
    kwargs = dict(frames=5, height=96, width=312, seed=1)
    info = synth.generate(root, preset="driving", sequences=2, **kwargs)
    seqs = [synth.render_drive("driving", index=i, **kwargs) for i in range(2)]
    return info, seqs


def _ground(height: float = 1.5) -> Plane:
    return Plane(np.array([0.0, height, 0.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]))


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    return pose_matrix(x, y, z, yaw)[0]


class TestRayCaster:
    K = kitti_intrinsics(H, W)

    def test_ground_plane_depth_is_h_fy_over_v_minus_cy(self):
        hits = cast_rays(self.K, np.eye(4), H, W, [_ground(1.5)])
        v = np.arange(H)
        below = v > self.K[1, 2]
        expected = 1.5 * self.K[1, 1] / (v[below] - self.K[1, 2])
        np.testing.assert_allclose(hits.depth[below], np.repeat(expected[:, None], W, 1), rtol=1e-5)
        assert (hits.depth[~below] == 0).all() and (hits.surface[~below] == -1).all()
        assert (hits.surface[below] == 0).all() and (hits.face[below] == 0).all()
        # Plane coordinates are (x, z) of the hit point: x = Z (u - cx) / fx.
        u = np.arange(W)
        np.testing.assert_allclose(hits.coords[0, -1], hits.depth[-1] * (u - self.K[0, 2]) / self.K[0, 0], rtol=1e-4)
        np.testing.assert_allclose(hits.coords[1, -1], hits.depth[-1], rtol=1e-5)

    def test_tilted_camera_sees_the_ground_at_h_over_the_ray_height(self):
        T_w_c = _pose(yaw=0.3)  # turned right and pitched down by 0.1 rad
        T_w_c[:3, :3] = T_w_c[:3, :3] @ np.array(
            [[1, 0, 0], [0, np.cos(0.1), np.sin(0.1)], [0, -np.sin(0.1), np.cos(0.1)]]
        )
        hits = cast_rays(self.K, T_w_c, H, W, [_ground(1.5)])
        v, u = np.mgrid[0:H, 0:W]
        rays = np.stack([(u - self.K[0, 2]) / self.K[0, 0], (v - self.K[1, 2]) / self.K[1, 1], np.ones_like(u, float)])
        down = np.einsum("j,jhw->hw", T_w_c[1, :3], rays)  # world y of each ray (per unit depth)
        expected = np.where(down > 0, 1.5 / np.where(down > 0, down, 1), 0)
        np.testing.assert_allclose(hits.depth, expected, rtol=1e-4, atol=1e-4)

    def test_box_face_at_a_known_distance(self):
        box = Box(_pose(0.2, 0.0, 12.0), np.array([1.0, 0.8, 2.0]))
        hits = cast_rays(self.K, np.eye(4), H, W, [_ground(1.5)], [box])
        front = (hits.surface == 1) & (hits.face == 4)  # the -z face looks at the camera
        assert front.sum() > 100
        np.testing.assert_allclose(hits.depth[front], 10.0, rtol=1e-6)
        # Its pixels are those whose rays pass through the face: |X - 0.2| < 1 and |Y| < 0.8 at Z = 10.
        v, u = np.mgrid[0:H, 0:W]
        X, Y = 10 * (u - self.K[0, 2]) / self.K[0, 0], 10 * (v - self.K[1, 2]) / self.K[1, 1]
        np.testing.assert_array_equal(front, (np.abs(X - 0.2) < 1.0) & (np.abs(Y) < 0.8))
        # Face coordinates run from the face's corner: (x + 1, y + 0.8) in the box frame.
        np.testing.assert_allclose(hits.coords[0][front], (X - 0.2 + 1.0)[front], atol=1e-4)
        np.testing.assert_allclose(hits.coords[1][front], (Y + 0.8)[front], atol=1e-4)

    def test_matches_a_brute_force_caster(self):
        """Culling and near-plane clipping lose nothing: compare with every ray against every box."""
        rng = np.random.default_rng(0)
        boxes = [
            Box(_pose(*rng.uniform([-8, -1, -6], [8, 1, 30]), rng.uniform(-3, 3)), rng.uniform(0.3, 4.0, 3))
            for _ in range(25)
        ]
        T_w_c = _pose(0.3, -0.2, 0.5, 0.2)
        outside = [(np.abs(invert_pose(b.T_w_o) @ T_w_c[:, 3])[:3] > b.half_size + 0.1).any() for b in boxes]
        boxes = [b for b, keep in zip(boxes, outside) if keep]
        hits = cast_rays(self.K, T_w_c, H, W, [_ground(1.5)], boxes)
        v, u = np.mgrid[0:H, 0:W]
        d_c = np.stack([(u - self.K[0, 2]) / self.K[0, 0], (v - self.K[1, 2]) / self.K[1, 1], np.ones((H, W))], -1)
        best = np.where(d_c @ T_w_c[1, :3] > 0, (1.5 - T_w_c[1, 3]) / (d_c @ T_w_c[1, :3]), np.inf)
        owner = np.where(np.isfinite(best), 0, -1)
        for k, box in enumerate(boxes, start=1):
            T_o_c = invert_pose(box.T_w_o) @ T_w_c
            d, o = d_c @ T_o_c[:3, :3].T, T_o_c[:3, 3]
            with np.errstate(divide="ignore", invalid="ignore"):
                t1, t2 = (-box.half_size - o) / d, (box.half_size - o) / d
            t_near, t_far = np.minimum(t1, t2).max(-1), np.maximum(t1, t2).min(-1)
            hit = (t_near <= t_far) & (t_near > 0.05) & (t_near < best)
            best, owner = np.where(hit, t_near, best), np.where(hit, k, owner)
        agree = hits.surface == owner
        assert agree.mean() > 0.999, agree.mean()  # ties at box edges may go either way
        np.testing.assert_allclose(hits.depth[agree & (owner >= 0)], best[agree & (owner >= 0)], rtol=1e-4)

    def test_boxes_behind_or_beside_the_camera(self):
        behind = Box(_pose(0, 0, -5), np.ones(3))
        side = Box(_pose(2.5, 0, 0), np.array([1.0, 1.0, 10.0]))  # straddles the image plane
        extent, z_min = project_boxes([behind, side], self.K, np.eye(4))
        assert np.isnan(extent[0]).all() and z_min[0] == np.inf
        assert z_min[1] == pytest.approx(0.05) and extent[1, 2] > W  # clipped at the near plane, off to the right
        hits = cast_rays(self.K, np.eye(4), H, W, [], [behind, side])
        assert not (hits.surface == 0).any()
        seen = hits.surface == 1
        assert seen.any() and (hits.face[seen] == 0).all()  # its -x face
        v, u = np.nonzero(seen)
        X = hits.depth[seen] * (u - self.K[0, 2]) / self.K[0, 0]
        np.testing.assert_allclose(X, 1.5, rtol=1e-5)

    def test_rejects_skew(self):
        K = self.K.copy()
        K[0, 1] = 0.5
        with pytest.raises(ValueError, match="skew"):
            cast_rays(K, np.eye(4), H, W, [_ground()])


class TestTextures:
    def test_atlas_samples_texels_exactly_and_wraps(self):
        rng = np.random.default_rng(0)
        tiles = [Texture(rng.uniform(0, 255, (32, 64, 3)).astype(np.float32), (0.1, 0.05)) for _ in range(2)]
        tiles.append(Texture(rng.uniform(0, 255, (20, 30, 3)).astype(np.float32), (0.02, 0.02), wrap=False))
        atlas = TextureAtlas(tiles)
        tiny = np.full((2, 3), 1e-4, np.float32)  # a footprint far below a texel: level 0, one tap
        # Texel (row 5, column 7) of tile 1 has its centre at (7.5 * 0.1, 5.5 * 0.05) m.
        coords = np.array([[0.75, 0.75 + 6.4, 0.75], [0.275, 0.275 - 1.6, 0.275]], np.float32)
        got = atlas.sample(np.array([1, 1, 0]), coords, tiny, tiny)
        np.testing.assert_allclose(got[0], tiles[1].levels[0][5, 7], atol=0.05)
        np.testing.assert_allclose(got[1], got[0], atol=0.05)  # one period away (6.4 m, 1.6 m)
        np.testing.assert_allclose(got[2], tiles[0].levels[0][5, 7], atol=0.05)
        beyond = atlas.sample(np.array([2]), np.array([[5.0], [-3.0]], np.float32), tiny[:, :1], tiny[:, :1])
        np.testing.assert_allclose(beyond[0], tiles[2].levels[0][0, -1], atol=0.05)  # clamped, not wrapped

    def test_large_footprints_average_the_texture(self):
        rng = np.random.default_rng(1)
        image = rng.uniform(0, 255, (64, 64, 3)).astype(np.float32)
        atlas = TextureAtlas([Texture(image, (0.01, 0.01))])
        n = 200
        coords = rng.uniform(0, 5, (2, n)).astype(np.float32)
        sharp = atlas.sample(np.zeros(n, int), coords, np.full((2, n), 1e-4, np.float32), np.zeros((2, n), np.float32))
        far = atlas.sample(np.zeros(n, int), coords, np.full((2, n), 1.0, np.float32), np.zeros((2, n), np.float32))
        assert sharp.std(0).mean() > 50 and far.std(0).mean() < 5
        np.testing.assert_allclose(far.mean(0), image.reshape(-1, 3).mean(0), atol=3)

    def test_periodic_noise_tiles(self):
        for sigma in (1.0, 9.0):  # full resolution and the coarse-grid path
            noise = periodic_noise(np.random.default_rng(2), (64, 128), sigma)
            seam = np.abs(noise[0] - noise[-1]).mean() + np.abs(noise[:, 0] - noise[:, -1]).mean()
            inside = np.abs(noise[1] - noise[0]).mean() + np.abs(noise[:, 1] - noise[:, 0]).mean()
            assert seam < 1.5 * inside, (sigma, seam, inside)
            assert noise.std() == pytest.approx(1.0, rel=1e-3)


class TestRoadAndStreet:
    def test_road_coordinates_round_trip(self):
        road = Road([0.004, -0.003], [150.0, 260.0], [0.3, 2.0], -100, 500)
        station, lateral = np.random.default_rng(0).uniform([-50, -14], [400, 14], (500, 2)).T
        back = road.to_road(*road.to_map(station, lateral))
        np.testing.assert_allclose(back[1], lateral, atol=0.002)
        np.testing.assert_allclose(back[0], station, atol=0.05)
        x, z, heading = road.centre(np.array([0.0]))
        assert (x[0], z[0], heading[0]) == (0.0, 0.0, 0.0)

    def test_paths_move_at_the_given_distance_and_face_their_way(self):
        path = RoadPath(np.zeros(50), np.arange(50.0))
        x, z, heading = path.at(np.array([-2.0, 10.0, 60.0]))
        np.testing.assert_allclose(z, [-2.0, 10.0, 60.0])
        np.testing.assert_allclose(x, 0.0, atol=1e-12)
        np.testing.assert_allclose(heading, 0.0, atol=1e-12)

    @pytest.mark.parametrize("preset", sorted(synth.DRIVING_PRESETS))
    def test_nothing_collides(self, preset):
        cfg = synth.DRIVING_PRESETS[preset]
        layout = make_street(np.random.default_rng([5, 0, 0]), cfg, 30)
        T = layout.T_map_c
        heading = np.arctan2(T[:, 0, 2], T[:, 2, 2])
        back = _EGO[2]  # the camera car's centre is behind the camera
        ego = pose_matrix(T[:, 0, 3] + back * np.sin(heading), 0, T[:, 2, 3] + back * np.cos(heading), heading)
        ego = _footprint(ego, (_EGO[0], 1.5, _EGO[1]), margin=0.0)
        prints = [_footprint(m.T_map_o, m.size, margin=0.0) for m in layout.movers]
        for i, a in enumerate(prints):
            assert not _overlap(a, ego).any(), layout.movers[i].kind
            for j in range(i):
                assert not _overlap(a, prints[j]).any(), (layout.movers[i].kind, layout.movers[j].kind)
        kinds = {m.kind for m in layout.movers}
        if preset == "driving-static":
            assert kinds == {"parked", "standing"}
        else:
            assert {"ahead", "oncoming", "parked", "walking"} <= kinds

    def test_layout_does_not_depend_on_the_image_size(self):
        a = synth.render_drive("driving", frames=2, height=32, width=104, seed=4)
        b = synth.render_drive("driving", frames=2, height=64, width=208, seed=4)
        np.testing.assert_array_equal(a.T_w_c, b.T_w_c)
        for oa, ob in zip(a.objects, b.objects):
            np.testing.assert_array_equal(oa.T_w_o, ob.T_w_o)
        # The same scene: a small pixel's ray passes through the middle of a 2x2 block of big pixels. On a
        # plane 1/Z is affine in the pixel: where a block sees one plane (its corners' 1/Z are affine),
        # the small pixel's 1/Z is their mean.
        blocks = b.depth[0].reshape(32, 2, 104, 2).transpose(0, 2, 1, 3).reshape(32, 104, 4)
        inverse = 1 / np.where(blocks > 0, blocks, np.inf)
        planar = (blocks.min(-1) > 0) & (
            np.abs(inverse[..., 0] + inverse[..., 3] - inverse[..., 1] - inverse[..., 2]) < 1e-4 * inverse.mean(-1)
        )
        agree = np.abs(a.depth[0] * inverse.mean(-1) - 1) < 1e-3
        assert planar.mean() > 0.5 and agree[planar].mean() > 0.95, (planar.mean(), agree[planar].mean())


def _warp(seq: synth.DriveSequence, t: int, T_src_tgt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frame t + 1 warped into frame t with frame t's depth; and where that is valid and unoccluded."""
    K = torch.from_numpy(seq.K)[None]
    src = torch.from_numpy(np.concatenate([seq.images[t + 1], seq.depth[t + 1][..., None]], -1).astype(np.float64))
    depth = torch.from_numpy(seq.depth[t].astype(np.float64))[None, None]
    warped, valid, z = inverse_warp_with_depth(src.permute(2, 0, 1)[None], depth, torch.from_numpy(T_src_tgt)[None], K)
    warped, valid, z = warped[0].permute(1, 2, 0).numpy(), valid[0, 0].numpy() > 0, z[0, 0].numpy()
    seen = valid & (np.abs(warped[..., 3] - z) < 0.01 * z)  # the source sees the same surface: not occluded
    return warped[..., :3], seen


class TestSequence:
    def test_shapes_and_conventions(self, clean):
        assert len(clean.images) == len(clean.gt) == len(clean.detections) == FRAMES
        assert clean.images[0].shape == (H, W, 3) and clean.images[0].dtype == np.uint8
        assert clean.depth.shape == (FRAMES, H, W) and clean.depth.dtype == np.float32
        np.testing.assert_array_equal(clean.T_w_c[0], np.eye(4))
        np.testing.assert_allclose(clean.K, kitti_intrinsics(H, W))
        sky = clean.depth == 0
        assert 0.01 < sky.mean() < 0.5 and (clean.object_map[sky] == -1).all()
        assert clean.depth.max() < 1000

    def test_masks_are_the_id_map_and_disjoint(self, clean):
        object_of = {o.track_id: k for k, o in enumerate(clean.objects) if o.track_id}
        for t, gt in enumerate(clean.gt):
            assert gt.masks.sum(0).max() <= 1
            for tid, mask, category in zip(gt.track_ids.tolist(), gt.masks, gt.category_ids.tolist()):
                np.testing.assert_array_equal(mask, clean.object_map[t] == object_of[tid])
                assert category == clean.objects[object_of[tid]].category
                x0, y0, x1, y1 = clean.boxes[t][tid]  # the full box holds the visible mask
                ys, xs = np.nonzero(mask)
                assert xs.min() >= x0 and xs.max() < x1 and ys.min() >= y0 and ys.max() < y1
            untracked = [k for k, o in enumerate(clean.objects) if not o.track_id]
            assert all((clean.object_map[t] == k).sum() < synth.CLEAN.noise.gt_min_area for k in untracked)
        firsts = {}
        for t, gt in enumerate(clean.gt):
            for tid in gt.track_ids.tolist():
                firsts.setdefault(tid, t)
        assert sorted(firsts) == list(range(1, len(firsts) + 1))
        assert sorted(firsts, key=lambda k: (firsts[k], k)) == sorted(firsts), "track ids by first appearance"

    def test_static_pixels_warp_with_the_true_pose(self, clean):
        for t in range(FRAMES - 1):
            T_src_tgt = invert_pose(clean.T_w_c[t + 1]) @ clean.T_w_c[t]
            warped, seen = _warp(clean, t, T_src_tgt)
            static = seen & (clean.object_map[t] < 0)
            error = np.abs(warped - clean.images[t]).mean(-1)[static]
            assert static.mean() > 0.4
            assert np.median(error) < 1.5 and np.percentile(error, 90) < 6, (t, np.median(error))
            still, seen = _warp(clean, t, np.eye(4))  # the wrong pose (a standing camera)
            assert np.median(np.abs(still - clean.images[t]).mean(-1)[seen & (clean.object_map[t] < 0)]) > 4

    def test_object_pixels_warp_with_their_motion(self, clean):
        medians, moving = [], 0
        for t in range(FRAMES - 1):
            ego = invert_pose(clean.T_w_c[t + 1]) @ clean.T_w_c[t]
            for k, obj in enumerate(clean.objects):
                if (clean.object_map[t] == k).sum() < 150:
                    continue
                T_src_tgt = (
                    invert_pose(clean.T_w_c[t + 1]) @ obj.T_w_o[t + 1] @ invert_pose(obj.T_w_o[t]) @ clean.T_w_c[t]
                )
                warped, seen = _warp(clean, t, T_src_tgt)
                # Its interior (bilinear samples at its outline mix in what is behind it), where unoccluded.
                mine = seen & cv2.erode((clean.object_map[t] == k).astype(np.uint8), np.ones((3, 3))).astype(bool)
                if mine.sum() < 100:
                    continue  # hidden in frame t + 1
                medians.append(np.median(np.abs(warped - clean.images[t]).mean(-1)[mine]))
                # Small far cars keep pixel-sized detail that bilinear resampling blurs by a grey level or two.
                assert medians[-1] < 3, (t, obj.kind, medians[-1])
                T_o_onext = object_motions(clean.T_w_c, obj.T_w_o)[0][t]
                if np.linalg.norm(T_o_onext[:3, 3]) > 0.3:  # it moves: the ego-motion alone does not explain it
                    still, seen = _warp(clean, t, ego)
                    wrong = np.abs(still - clean.images[t]).mean(-1)[seen & (clean.object_map[t] == k)]
                    moving += int(wrong.size == 0 or np.median(wrong) > max(4, 2 * medians[-1]))
        assert len(medians) >= 10 and moving >= 5, (len(medians), moving)
        assert np.median(medians) < 1.0, medians

    def test_object_motions_compose(self, clean):
        obj = next(o for o in clean.objects if o.kind == "oncoming")
        T_o_onext, pose_1to2, pose_2to1 = object_motions(clean.T_w_c, obj.T_w_o)
        np.testing.assert_allclose(obj.T_w_o[:-1] @ T_o_onext, obj.T_w_o[1:], atol=1e-9)
        corner = np.array([0.9, -0.7, 2.0, 1.0])  # a point of the object, object frame
        for t in range(FRAMES - 1):
            at_t = invert_pose(clean.T_w_c[t]) @ obj.T_w_o[t] @ corner  # camera t
            at_next = invert_pose(clean.T_w_c[t + 1]) @ obj.T_w_o[t + 1] @ corner  # camera t + 1
            ego_1to2 = invert_pose(clean.T_w_c[t + 1]) @ clean.T_w_c[t]
            np.testing.assert_allclose(pose_1to2[t] @ ego_1to2 @ at_t, at_next, atol=1e-9)
            np.testing.assert_allclose(pose_2to1[t] @ invert_pose(ego_1to2) @ at_next, at_t, atol=1e-9)
        assert T_o_onext[:, 2, 3].mean() > 0.4  # forward along its own z, about 1 m per frame

    def test_traffic_the_other_stages_need(self):
        """Cars ahead at the camera's speed hold still in the image; oncoming ones grow many times."""
        seq = synth.render_drive("driving-clean", frames=30, height=64, width=208, seed=0, index=2)
        areas = defaultdict(list)
        for gt in seq.gt:
            for tid, mask in zip(gt.track_ids.tolist(), gt.masks):
                areas[tid].append(int(mask.sum()))
        kinds = {o.track_id: o.kind for o in seq.objects if o.track_id}
        growth = [max(a) / min(a) for tid, a in areas.items() if kinds[tid] == "oncoming"]
        assert max(growth) > 20, growth
        assert {"parked", "oncoming", "crossing"} <= set(kinds.values())
        # The infinite-depth case: in most sequences some car ahead keeps its place in front of the camera.
        still = 0
        for index in range(5):
            layout = make_street(np.random.default_rng([0, index, 0]), synth.DRIVING, 30)
            in_camera = [invert_pose(layout.T_map_c) @ m.T_map_o for m in layout.movers if m.kind == "ahead"]
            still += any(np.ptp(T[:, :3, 3], 0).max() < 0.2 and T[0, 2, 3] > 7 for T in in_camera)
        assert still >= 3, still

    def test_false_blobs_stick_to_the_scene(self, clean):
        placement = _BlobPlacement(H, W, H / 256, clean.depth, clean.T_w_c, clean.K)
        anchor = placement.anchor(0, np.array([300.0, 100.0]), np.array([6.0, 4.0]))
        centre, half = placement.footprint(anchor, 0)
        np.testing.assert_allclose(centre, [300.0, 100.0], atol=1e-6)
        np.testing.assert_allclose(half, [6.0, 4.0], rtol=1e-6)
        later, half_later = placement.footprint(anchor, 4)
        point = anchor[0]
        camera = invert_pose(clean.T_w_c[4]) @ np.append(point, 1.0)
        np.testing.assert_allclose(later, (clean.K @ camera[:3])[:2] / camera[2], atol=1e-6)
        assert half_later[0] > half[0]  # the camera came closer: it grew

    def test_bad_arguments(self):
        with pytest.raises(ValueError, match="unknown driving preset"):
            synth.render_drive("foggy")
        with pytest.raises(ValueError):
            synth.render_drive("driving", frames=0)
        for override in ({"camera_speed": (2.0, 1.0)}, {"parked": 1.5}, {"lanes": 0}, {"curvature": 0.05}):
            with pytest.raises(ValueError):
                dataclasses.replace(synth.DRIVING, **override)


class TestFiles:
    def test_every_file_and_its_contents(self, dataset):
        info, seqs = dataset
        root = info.root
        for seq in seqs:
            stems = [f"{t:06d}" for t in range(5)]
            assert sorted(p.stem for p in (root / "input" / seq.name).glob("*.png")) == stems
            np.testing.assert_allclose(np.loadtxt(root / "input" / seq.name / "cam.txt"), seq.K, atol=1e-6)
            for t, stem in enumerate(stems):
                depth = np.load(root / "gt" / "depth" / seq.name / f"{stem}.npy")
                assert depth.dtype == np.float32 and depth.shape == (96, 312)
                np.testing.assert_array_equal(depth, seq.depth[t])
            poses = np.loadtxt(root / "gt" / "poses" / f"{seq.name}.txt")
            assert poses.shape == (5, 12)
            np.testing.assert_allclose(poses.reshape(5, 3, 4), seq.T_w_c[:, :3], atol=1e-11)
            np.testing.assert_array_equal(poses[0], np.eye(4)[:3].ravel())
            mots = read_mots(root / "gt" / f"{seq.name}.txt")
            assert {o.track_id for o in mots} == {tid for g in seq.gt for tid in g.track_ids.tolist()}

    def test_objects_file(self, dataset):
        info, seqs = dataset
        for seq in seqs:
            meta = json.loads((info.root / "gt" / "objects" / f"{seq.name}.json").read_text())
            assert meta["sequence"] == seq.name and meta["stems"] == [f"{t:06d}" for t in range(5)]
            tracked = {o.track_id: o for o in seq.objects if o.track_id}
            assert [o["track_id"] for o in meta["objects"]] == sorted(tracked)
            for entry in meta["objects"]:
                obj = tracked[entry["track_id"]]
                assert (entry["category_id"], entry["kind"]) == (obj.category, obj.kind)
                assert entry["category"] == {3: "car", 1: "person"}[obj.category]
                T_w_o = np.array(entry["T_w_o"]).reshape(-1, 3, 4)
                np.testing.assert_allclose(T_w_o, obj.T_w_o[:, :3], atol=1e-6)
                motions = object_motions(seq.T_w_c, obj.T_w_o)
                for key, expected in zip(("T_o_onext", "obj_pose_1to2", "obj_pose_2to1"), motions):
                    np.testing.assert_allclose(np.array(entry[key]).reshape(-1, 3, 4), expected[:, :3], atol=1e-6)
                frames = [t for t, g in enumerate(seq.gt) if entry["track_id"] in g.track_ids]
                assert entry["visible_frames"] == frames

    def test_detections_read_back_with_pycocotools(self, dataset):
        info, seqs = dataset
        coco = COCO(str(info.root / "detections.json"))
        images = sorted(coco.dataset["images"], key=lambda im: im["id"])
        assert len(images) == 10
        for k, image in enumerate(images):
            seq, t = seqs[k // 5], k % 5
            assert image["file_name"] == f"{seq.name}/{t:06d}.png"
            anns = coco.loadAnns(coco.getAnnIds(imgIds=image["id"]))
            assert len(anns) == len(seq.detections[t])
            for ann, mask, category in zip(anns, seq.detections[t].masks, seq.detections[t].category_ids):
                np.testing.assert_array_equal(coco.annToMask(ann).astype(bool), mask)
                assert ann["category_id"] == int(category)
        assert info.stats["false_detections"] > 0 and info.stats["tracks"] > 5

    def test_synth_json_reproduces_the_run(self, dataset, tmp_path):
        info, _ = dataset
        meta = json.loads((info.root / "synth.json").read_text())
        assert synth.DrivingConfig(**meta["config"]) == synth.DRIVING
        again = synth.generate(
            tmp_path,
            preset=meta["preset"],
            sequences=1,
            frames=meta["frames"],
            height=meta["height"],
            width=meta["width"],
            seed=meta["seed"],
            **meta["config"],
        )
        written = [
            p for p in sorted(info.root.rglob("*")) if p.is_file() and "seq0000" in str(p.relative_to(info.root))
        ]
        assert len(written) == 5 + 1 + 5 + 3  # frames, cam.txt, depth maps, MOTS + poses + objects
        for path in written:
            assert path.read_bytes() == (again.root / path.relative_to(info.root)).read_bytes(), path

    def test_cli_writes_every_file(self, tmp_path):
        out = tmp_path / "drive"
        args = ["synth", str(out), "--preset", "driving", "--sequences", "1", "--frames", "3"]
        result = CliRunner().invoke(main, [*args, "--height", "48", "--width", "160"])
        assert result.exit_code == 0, result.output
        expected = [f"input/seq0000/{t:06d}.png" for t in range(3)] + ["input/seq0000/cam.txt"]
        expected += [f"gt/depth/seq0000/{t:06d}.npy" for t in range(3)]
        expected += ["gt/seq0000.txt", "gt/poses/seq0000.txt", "gt/objects/seq0000.json"]
        expected += ["detections.json", "synth.json"]
        assert sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()) == sorted(expected)
        bad = CliRunner().invoke(main, ["synth", str(tmp_path / "x"), "--preset", "foggy"])
        assert bad.exit_code == 2 and "unknown preset 'foggy'" in bad.output


def test_a_street_is_built_where_rounding_puts_a_station_at_a_side_streets_edge():
    # Seed 14's second sequence of 60 frames: a building station past a side street came out
    # 65.435 - 59.935 < 5.5 m from it in floating point, and the building loop stayed there for ever
    # (`vis-annotate synth --preset driving --seed 14` never finished). In a process of its own,
    # so that a regression fails here instead of hanging the suite.
    code = (
        "import numpy as np; from vis_annotate.synth.driving.street import make_street; "
        "from vis_annotate.synth.driving.presets import as_driving_config; "
        "layout = make_street(np.random.default_rng([14, 1, 0]), as_driving_config('driving'), 60); "
        "print(len(layout.buildings))"
    )
    assert int(python_stdout(code)) > 20
