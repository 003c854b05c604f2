"""Point-to-point transport of record arrays between ranks."""
from __future__ import annotations

import numpy as np
from mpi4py import MPI


def alltoallv_records(comm: MPI.Comm, records: np.ndarray, dest: np.ndarray) -> np.ndarray:
    """Send each record to rank ``dest[k]``; return what this rank receives.

    The received records come ordered by source rank, and within one source in the
    order the sender held them, so the result does not depend on timing.
    """
    size = comm.size
    order = np.argsort(dest, kind="stable")
    sendbuf = np.ascontiguousarray(records[order])
    counts = np.bincount(dest, minlength=size).astype(np.int64)
    recv_counts = np.empty(size, dtype=np.int64)
    comm.Alltoall(counts, recv_counts)
    item = records.dtype.itemsize
    recvbuf = np.empty(int(recv_counts.sum()), dtype=records.dtype)
    if size == 1:
        return sendbuf
    _alltoallv_bytes(comm, sendbuf, counts * item, recvbuf, recv_counts * item)
    return recvbuf


def _displacements(counts: np.ndarray) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)


def _alltoallv_bytes(comm, sendbuf, send_bytes, recvbuf, recv_bytes) -> None:
    # MPI counts are C ints: beyond 2 GiB in one message the exchange must be split.
    limit = np.iinfo(np.int32).max
    if send_bytes.sum() > limit or recv_bytes.sum() > limit:
        raise OverflowError("one exchange moves more than 2 GiB; use more ranks")
    comm.Alltoallv(
        [sendbuf.view(np.uint8), (send_bytes.astype(np.int32), _displacements(send_bytes).astype(np.int32)), MPI.BYTE],
        [recvbuf.view(np.uint8), (recv_bytes.astype(np.int32), _displacements(recv_bytes).astype(np.int32)), MPI.BYTE],
    )


class SparseExchange:
    """A fixed communication pattern: rank r sends ``send_counts[d]`` items to each
    rank d and receives ``recv_counts[s]`` from each rank s, over and over.

    Only ranks with something to send or receive are contacted (non-blocking
    point-to-point), so a refresh costs one message per neighbour, not a collective.
    The items sent to oneself are copied without MPI.
    """

    def __init__(self, comm: MPI.Comm, send_counts: np.ndarray, recv_counts: np.ndarray | None = None):
        self.comm = comm
        self.send_counts = np.asarray(send_counts, dtype=np.int64)
        if recv_counts is None:
            recv_counts = np.empty(comm.size, dtype=np.int64)
            comm.Alltoall(self.send_counts, recv_counts)
        self.recv_counts = np.asarray(recv_counts, dtype=np.int64)
        self.send_offsets = np.concatenate([[0], np.cumsum(self.send_counts)])
        self.recv_offsets = np.concatenate([[0], np.cumsum(self.recv_counts)])
        me = comm.rank
        self._partners_send = [d for d in range(comm.size) if d != me and self.send_counts[d] > 0]
        self._partners_recv = [s for s in range(comm.size) if s != me and self.recv_counts[s] > 0]

    @property
    def n_send(self) -> int:
        return int(self.send_offsets[-1])

    @property
    def n_recv(self) -> int:
        return int(self.recv_offsets[-1])

    def run(self, sendbuf: np.ndarray, tag: int = 17) -> np.ndarray:
        """Exchange ``sendbuf`` (items ordered by destination rank, any trailing shape
        and dtype); return the received items ordered by source rank."""
        comm, me = self.comm, self.comm.rank
        sendbuf = np.ascontiguousarray(sendbuf)
        out = np.empty((self.n_recv,) + sendbuf.shape[1:], dtype=sendbuf.dtype)
        so, ro = self.send_offsets, self.recv_offsets
        reqs = []
        for s in self._partners_recv:
            reqs.append(comm.Irecv(_bytes(out[ro[s]:ro[s + 1]]), source=s, tag=tag))
        for d in self._partners_send:
            reqs.append(comm.Isend(_bytes(sendbuf[so[d]:so[d + 1]]), dest=d, tag=tag))
        out[ro[me]:ro[me + 1]] = sendbuf[so[me]:so[me + 1]]
        MPI.Request.Waitall(reqs)
        return out


def _bytes(a: np.ndarray):
    # Send any dtype (records included) as raw bytes of a contiguous slice.
    return [a.view(np.uint8).reshape(-1) if a.size else np.empty(0, np.uint8), MPI.BYTE]
