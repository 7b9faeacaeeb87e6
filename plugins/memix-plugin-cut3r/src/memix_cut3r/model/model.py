"""``Cut3rModel``: a fresh inference implementation of CUT3R's ``ARCroco3DStereo``.

Its ``state_dict`` has exactly the names and shapes of the released checkpoints (the DPT
head's alias keys included). The model knows nothing of memix: the recurrent loop calls
``_recurrent_rollout`` (candidate state from the previous state, the image tokens and the
pose query), then the pose-memory write, the heads, and the commit with the view's
``img_mask & update`` and ``reset`` flags (docs/cut3r.md, "Model").

Views are dicts as in the official demos: ``img`` [B, 3, H, W] in [−1, 1], optionally
``ray_map`` [B, H, W, 6], ``img_mask``/``ray_mask``/``update``/``reset`` [B] bool.
Per-frame outputs (dict, insertion order as upstream): ``pts3d_in_self_view``
[B, H, W, 3] (own camera), ``conf_self`` [B, H, W], ``rgb`` [B, H, W, 3] in (−1, 1),
``camera_pose`` [B, 7] (translation, real-first unit quaternion; camera-to-world),
``pts3d_in_other_view`` [B, H, W, 3] (first frame's camera), ``conf`` [B, H, W], plus
``camera_to_world`` [B, 4, 4] built from ``camera_pose``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import torch
from torch import nn

from .config import Cut3rConfig
from .decoder import DecoderMixin
from .encoder import EncoderMixin, _mask
from .heads import DPTPts3dPose, LinearPts3dPose
from .heads.postprocess import pose_encoding_to_camera
from .memory import LocalMemory
from .rope import RoPE2D


@dataclass
class Cut3rState:
    """The recurrent state carried between frames (batch B).

    Attributes:
        state_feat: S_t [B, S, D], the state the next frame's decoder reads.
        mem: pose memory [B, M, 2D].
        state_pos: state positions [B, S, 2] int64.
        init_state_feat / init_mem: the values a ``reset`` restores.
        use_pose_token: [B] bool, the next frame's pose query is the learned pose token
            (frame 0; after a reset too if ``pose_query_after_reset == 'pose_token'``).
        after_reset: [B] bool, the previous frame carried ``reset``.
        frames: frames processed since the stream started.
    """

    state_feat: torch.Tensor
    mem: torch.Tensor
    state_pos: torch.Tensor
    init_state_feat: torch.Tensor
    init_mem: torch.Tensor
    use_pose_token: torch.Tensor
    after_reset: torch.Tensor
    frames: int = 0


class Cut3rModel(EncoderMixin, DecoderMixin, nn.Module):
    """CUT3R (ARCroco3DStereo) for inference. Build with a :class:`Cut3rConfig`."""

    def __init__(self, config: Cut3rConfig):
        nn.Module.__init__(self)
        self.config = config
        c = config
        E, D = c.enc_embed_dim, c.dec_embed_dim
        self.rope = RoPE2D(c.rope_freq)
        self.pose_token = nn.Parameter(torch.zeros(1, 1, D))
        self.masked_img_token = nn.Parameter(torch.zeros(1, E))
        self.masked_ray_map_token = nn.Parameter(torch.zeros(1, E))
        self._build_image_encoder()
        self._build_image_decoder()
        self._build_ray_encoder()
        self.pose_retriever = LocalMemory(c.local_mem_size, E, D, c.dec_num_heads)
        self._build_state_decoder()
        head_args = dict(
            dec_embed_dim=D,
            dec_num_heads=c.dec_num_heads,
            patch_size=c.patch_size,
            rope=self.rope,
            depth_mode=c.depth_mode,
            conf_mode=c.conf_mode,
            pose_mode=c.pose_mode,
            has_rgb=c.rgb_head,
        )
        if c.head_type == "linear":
            self.downstream_head = LinearPts3dPose(**head_args, mlp_ratio=c.mlp_ratio)
        else:
            self.downstream_head = DPTPts3dPose(enc_embed_dim=E, **head_args)

    # ------------------------------------------------------------------ state
    def initial_state(self, batch: int = 1, device: torch.device | str | None = None) -> Cut3rState:
        """The state before frame 0 (``decoder_embed_state(register_tokens)``, initial memory)."""
        device = torch.device(device) if device is not None else self.pose_token.device
        state_feat, state_pos = self._init_state(batch, device)
        mem = self.pose_retriever.mem.expand(batch, -1, -1)
        return Cut3rState(
            state_feat=state_feat,
            mem=mem,
            state_pos=state_pos,
            init_state_feat=state_feat.clone(),
            init_mem=mem.clone(),
            use_pose_token=torch.ones(batch, dtype=torch.bool, device=device),
            after_reset=torch.zeros(batch, dtype=torch.bool, device=device),
        )

    def _pose_query(self, global_feat: torch.Tensor, rs: Cut3rState) -> torch.Tensor:
        """Pose query [B, 1, D]: the learned token where ``use_pose_token``, else the
        retriever's answer for ḡ = mean(feat) [B, 1, E] and the current memory."""
        B = global_feat.shape[0]
        token = self.pose_token.expand(B, -1, -1)
        if bool(rs.use_pose_token.all()):
            return token
        asked = self.pose_retriever.inquire(global_feat, rs.mem)
        if not bool(rs.use_pose_token.any()):
            return asked
        return torch.where(rs.use_pose_token[:, None, None], token, asked)

    # ------------------------------------------------------------------ one frame
    def forward_step(
        self, view: dict, rs: Cut3rState | None = None, *, return_aux: bool = False
    ) -> tuple[dict[str, torch.Tensor], Cut3rState] | tuple[dict, Cut3rState, dict]:
        """Run one frame and commit it. Returns ``(outputs, next_state)`` (and an ``aux``
        dict with ``feat``, ``pose_in``, ``new_mem``, ``rollout_state`` if ``return_aux``).

        The outputs depend only on ``rs`` and the view; the commit writes
        ``S_t = rollout_state`` and the new memory where ``img_mask & update``, then
        restores the initial values where ``reset`` (copies, not arithmetic).
        """
        img = view["img"]
        B, H, W = img.shape[0], img.shape[-2], img.shape[-1]
        feat, pos = self.encode_view(view)
        if rs is None:
            rs = self.initial_state(B, feat.device)
        g = feat.mean(dim=1, keepdim=True)
        pose_feat = self._pose_query(g, rs)
        pose_pos = -torch.ones(B, 1, 2, device=feat.device, dtype=pos.dtype)
        img_mask = _mask(view.get("img_mask"), B, True, feat.device)
        update = view.get("update")
        reset = view.get("reset")
        new_state, dec = self._recurrent_rollout(
            rs.state_feat,
            rs.state_pos,
            feat,
            pos,
            pose_feat,
            pose_pos,
            rs.init_state_feat,
            img_mask=img_mask,
            reset_mask=None if reset is None else _mask(reset, B, False, feat.device),
            update=None if update is None else _mask(update, B, True, feat.device),
        )
        new_mem = self.pose_retriever.update_mem(rs.mem, g, dec[-1][:, 0:1])
        L = self.config.dec_depth
        head_input = [dec[0], dec[L * 2 // 4][:, 1:], dec[L * 3 // 4][:, 1:], dec[L]]
        res = self.downstream_head(head_input, (H, W), pos=pos)
        res["camera_to_world"] = pose_encoding_to_camera(res["camera_pose"])

        write = img_mask
        if update is not None:
            write = write & _mask(update, B, True, feat.device)
        w = write[:, None, None]
        w_state = w
        if self.config.state_write_rule == "ttsa3r" and rs.frames > 0:
            w_state = (write | ~rs.after_reset)[:, None, None]
        state_feat = torch.where(w_state, new_state, rs.state_feat)
        mem = torch.where(w, new_mem, rs.mem)
        use_pose_token = torch.zeros_like(rs.use_pose_token)
        after_reset = torch.zeros_like(rs.after_reset)
        if reset is not None:
            r = _mask(reset, B, False, feat.device)
            after_reset = r.clone()
            if bool(r.any()):
                state_feat = torch.where(r[:, None, None], rs.init_state_feat, state_feat)
                mem = torch.where(r[:, None, None], rs.init_mem, mem)
                if self.config.pose_query_after_reset == "pose_token":
                    use_pose_token = r.clone()
        nxt = Cut3rState(
            state_feat=state_feat,
            mem=mem,
            state_pos=rs.state_pos,
            init_state_feat=rs.init_state_feat,
            init_mem=rs.init_mem,
            use_pose_token=use_pose_token,
            after_reset=after_reset,
            frames=rs.frames + 1,
        )
        if return_aux:
            aux = {
                "feat": feat,
                "pose_in": pose_feat,
                "new_mem": new_mem,
                "rollout_state": new_state,
            }
            return res, nxt, aux
        return res, nxt

    # ------------------------------------------------------------------ sequences
    def forward_recurrent(self, views: Iterable[dict]) -> list[dict[str, torch.Tensor]]:
        """Run a whole sequence frame by frame from the initial state; one output dict per view."""
        rs = None
        outs = []
        for view in views:
            res, rs = self.forward_step(view, rs)
            outs.append(res)
        return outs

    def forward(self, views: Iterable[dict]) -> list[dict[str, torch.Tensor]]:
        """Same as :meth:`forward_recurrent`."""
        return self.forward_recurrent(views)
