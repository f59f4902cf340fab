"""gspr.client against a real ``gspr serve`` over HTTP: typed answers, paging, errors, and retries that reuse
their Idempotency-Key so that an answer lost on the way back is replayed, not redone."""

from __future__ import annotations

import httpx
import numpy as np
import pytest

from gspr.client import ApiError, Client, RetryPolicy
from tests.service.conftest import ADMIN_KEY, CLIENT_KEY

DIM = 8


class LoseFirstAnswers(httpx.HTTPTransport):
    """Sends every request to the server, but drops the answer of the first ``n`` POSTs (as a proxy that
    resets the connection after forwarding would)."""

    def __init__(self, n: int):
        super().__init__()
        self.n, self.seen = n, []

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        response = super().handle_request(request)
        if request.method == "POST":
            self.seen.append(request.headers.get("idempotency-key"))
            if self.n > 0:
                self.n -= 1
                response.read()
                raise httpx.ReadError("connection reset after the request was sent", request=request)
        return response


def _unit(rng, n):
    d = rng.normal(size=(n, DIM))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_maps_places_and_fast_path(live_server):
    rng = np.random.default_rng(0)
    with Client(live_server.url, ADMIN_KEY) as admin, Client(live_server.url, CLIENT_KEY) as client:
        m = admin.create_map("client-a", description="typed")
        assert m.name == "client-a" and m.descriptor_dim == DIM and m.places == 0
        assert admin.create_map("client-a", exist_ok=True).created_at == m.created_at
        with pytest.raises(ApiError) as err:
            admin.create_map("client-a")
        assert err.value.status == 409 and err.value.field == "name"
        t = admin.create_traversal("client-a", "d")
        assert t.role == "database" and t.places == 0 and admin.traversal_or_none("client-a", "nope") is None
        descriptors = _unit(rng, 5)
        poses = [np.eye(4) for _ in range(5)]
        for i, p in enumerate(poses):
            p[0, 3] = 4.0 * i
        assert admin.add_places("client-a", "d", descriptors, poses, range(5), batch=2) == (5, 0)
        assert admin.add_places("client-a", "d", descriptors, poses, range(5)) == (0, 5)
        hits = client.query_descriptor("client-a", descriptors[3], k=2)
        assert hits[0].window_index == 3 and hits[0].xy[0] == pytest.approx(12.0)
        assert hits[0].descriptor_distance_sq == pytest.approx(0.0, abs=1e-6) and hits[0].score == pytest.approx(1.0)
        assert [p.window_index for p in client.places("client-a", page=2)] == [0, 1, 2, 3, 4]
        with pytest.raises(ApiError) as err:
            client.query_descriptor("client-a", descriptors[0][:4])
        assert err.value.status == 422 and err.value.field == "body.descriptor"
        with pytest.raises(ApiError) as err:
            client.create_map("not-allowed")
        assert err.value.status == 403


def test_a_lost_answer_is_retried_with_the_same_idempotency_key(live_server):
    rng = np.random.default_rng(1)
    with Client(live_server.url, ADMIN_KEY) as admin:
        admin.create_map("client-b")
        admin.create_traversal("client-b", "d")
    lossy = LoseFirstAnswers(1)
    with Client(live_server.url, ADMIN_KEY, transport=lossy, retry=RetryPolicy(backoff_s=0.01)) as c:
        # the first attempt created the places; the retry is answered with that first answer, not "unchanged"
        assert c.add_places("client-b", "d", _unit(rng, 3), [np.eye(4)] * 3, [0.0, 1.0, 2.0]) == (3, 0)
    assert len(lossy.seen) == 2 and lossy.seen[0] == lossy.seen[1] and lossy.seen[0]
    with Client(live_server.url, ADMIN_KEY) as admin:
        assert admin.get_map("client-b").places == 3


def test_unreachable_server_gives_up_after_the_attempts():
    with Client("http://127.0.0.1:9", retry=RetryPolicy(attempts=2, backoff_s=0.01)) as c:
        with pytest.raises(httpx.ConnectError):
            c.ready()


def test_a_verified_hit_keeps_every_field_the_server_sends():
    """The server's hit model, filled in as a verified window query answers it, read back by the client: the
    verification's fields, the estimated pose and the verdict survive; a field the client does not know yet is
    ignored."""
    from gspr.client import Job
    from gspr_service.api.schemas.jobs import HitVerification, PlaceHit

    pose = np.eye(4)
    pose[:3, 3] = [10.0, -2.0, 0.1]
    v = HitVerification(verified=True, fitness=0.8, rmse_m=0.12, inliers=900, relative_transform=list(np.eye(4).flat),
                        estimated_pose=list(pose.flat), covariance=[0.0] * 36, neighbour_of=7)
    hit = PlaceHit(place_id=3, traversal="day", window_index=4, window_id="day/4", pose=list(np.eye(4).flat),
                   timestamp=1.0, descriptor_distance_sq=0.2, distance=0.2, score=0.9, verification=v)
    sent = hit.model_dump(mode="json")
    assert set(sent["verification"]) == set(HitVerification.model_fields)
    sent["verification"]["added_by_a_newer_server"] = 1
    job = Job("j", "/v1/jobs/j", "query", "m", "succeeded", 1.0, "done", 1, None, 0.0, 1.0,
              {"places": [sent], "match": "ambiguous"})
    got = job.places[0]
    assert got.verification is not None and got.verification.verified and got.verification.neighbour_of == 7
    np.testing.assert_allclose(got.verification.pose, pose)
    assert {f: getattr(got.verification, f) for f in HitVerification.model_fields} == {
        k: v for k, v in sent["verification"].items() if k in HitVerification.model_fields}
    assert job.match == "ambiguous"
