// TrackService, SurfaceService and InfoService: the built-in tracks, the surface catalogue, and
// the server's own description.
#include <algorithm>
#include <cmath>
#include <map>
#include <mutex>
#include <vector>

#include "server/api.h"
#include "server/build_info.h"
#include "server/services.h"
#include "sim/builtin_tracks.h"

namespace driftlab {
namespace {

class TrackServiceImpl final : public pb::TrackService::CallbackService {
 public:
  explicit TrackServiceImpl(ServiceEnv* env) : env_(env) {}

  grpc::ServerUnaryReactor* GetTrack(grpc::CallbackServerContext* ctx,
                                     const pb::GetTrackRequest* req, pb::Track* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    StatusOr<std::string> name = ParseKey(req->name(), "tracks", "name");
    Status s = name.status();
    if (s.ok()) s = Describe(*name, resp, /*with_centreline=*/true);
    reactor->Finish(ToGrpc(s, "name"));
    return reactor;
  }
  grpc::ServerUnaryReactor* ListTracks(grpc::CallbackServerContext* ctx,
                                       const pb::ListTracksRequest* req,
                                       pb::ListTracksResponse* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    reactor->Finish(ToGrpc(List(*req, resp)));
    return reactor;
  }

 private:
  Status List(const pb::ListTracksRequest& req, pb::ListTracksResponse* resp) {
    StatusOr<int> size = PageSize(req.page_size(), 100);
    if (!size.ok()) return size.status();
    std::string after;
    if (!req.page_token().empty()) {
      StatusOr<std::string> cursor = DecodePageToken(req.page_token(), "tracks");
      if (!cursor.ok()) return cursor.status();
      after = *cursor;
    }
    std::map<std::string, bool> names;  // Sorted by name.
    for (const BuiltinTrackInfo& info : ListBuiltinTracks()) names[info.name] = true;
    int n = 0;
    for (auto it = names.upper_bound(after); it != names.end(); ++it) {
      if (n == *size) {
        resp->set_next_page_token(EncodePageToken("tracks", resp->tracks(n - 1).name().substr(7)));
        break;
      }
      if (Status s = Describe(it->first, resp->add_tracks()); !s.ok()) return s;
      ++n;
    }
    return Status::Ok();
  }

  Status Describe(const std::string& name, pb::Track* out, bool with_centreline = false) {
    StatusOr<std::shared_ptr<const Track>> track = Cached(name);
    if (!track.ok())
      return Status(track.status().code(), QuoteInput(name) + ": " + track.status().message());
    out->set_name("tracks/" + name);
    out->set_length_m((*track)->length_m());
    out->set_closed((*track)->closed());
    if (with_centreline) {
      const Track& t = **track;
      const double length = t.length_m();
      const int rows = std::max(2, std::min(20000, static_cast<int>(std::ceil(length)) + 1));
      TraceTable table;
      std::vector<double> s(rows), x(rows), y(rows), heading(rows), left(rows), right(rows);
      for (int i = 0; i < rows; ++i) {
        // An open track's last row at its end; a closed one's just before the start again.
        s[i] = length * i / (t.closed() ? rows : rows - 1);
        const PathPose p = t.centreline().Evaluate(s[i]);
        x[i] = p.position_m.x();
        y[i] = p.position_m.y();
        heading[i] = p.heading_rad;
        left[i] = t.WidthLeft(s[i]);
        right[i] = t.WidthRight(s[i]);
      }
      table.AddColumn("s_m", s);
      table.AddColumn("x_m", x);
      table.AddColumn("y_m", y);
      table.AddColumn("heading_rad", heading);
      table.AddColumn("width_left_m", left);
      table.AddColumn("width_right_m", right);
      ToProto(table, out->mutable_centreline());
    }
    return Status::Ok();
  }

  // The listed built-in tracks are cached; any other name (a generated track with parameters,
  // "straight:length=20") is loaded each time, so that names cannot grow the cache.
  StatusOr<std::shared_ptr<const Track>> Cached(const std::string& name) {
    std::lock_guard<std::mutex> lock(mu_);
    if (listed_.empty()) {
      for (const BuiltinTrackInfo& info : ListBuiltinTracks()) listed_[info.name] = true;
    }
    if (listed_.count(name) == 0) {
      StatusOr<Track> t = LoadBuiltinTrack(name);
      if (!t.ok()) return t.status();
      return std::shared_ptr<const Track>(std::make_shared<Track>(std::move(t).value()));
    }
    auto it = cache_.find(name);
    if (it == cache_.end()) {
      StatusOr<Track> t = LoadBuiltinTrack(name);
      if (!t.ok()) return t.status();
      it = cache_.emplace(name, std::make_shared<const Track>(std::move(t).value())).first;
    }
    return it->second;
  }

  ServiceEnv* env_;
  std::mutex mu_;
  std::map<std::string, std::shared_ptr<const Track>> cache_;
  std::map<std::string, bool> listed_;
};

class InfoServiceImpl final : public pb::InfoService::CallbackService {
 public:
  explicit InfoServiceImpl(ServiceEnv* env) : env_(env) {}

  grpc::ServerUnaryReactor* GetServerInfo(grpc::CallbackServerContext* ctx,
                                          const pb::GetServerInfoRequest* req,
                                          pb::ServerInfo* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    resp->set_version(kDriftlabVersion);
    resp->set_build(kDriftlabBuild);
    SetTimestamp(env_->started_unix_s, resp->mutable_start_time());
    // Paths tell an attacker where to look: admins only.
    if (caller.may(Scope::kAdmin)) resp->set_database(env_->store->location());
    resp->set_tls(!env_->options.tls_cert_file.empty());
    resp->set_tokens(env_->options.tokens != nullptr);
    resp->set_principal(caller.name);
    resp->set_scope(ScopeName(caller.scope));
    resp->set_max_queued_jobs_per_principal(env_->runner->max_queued_per_principal());
    resp->set_max_sessions_per_principal(env_->sessions->limits().max_sessions_per_principal);
    resp->set_workers(env_->runner->workers());
    resp->set_executor(env_->executor ? env_->executor->name() : "local");
    resp->set_queue_limit(env_->runner->queue_limit());
    resp->set_open_sessions(env_->sessions->open());
    resp->set_max_sessions(env_->sessions->limits().max_sessions);
    reactor->Finish(grpc::Status::OK);
    return reactor;
  }

 private:
  ServiceEnv* env_;
};

class SurfaceServiceImpl final : public pb::SurfaceService::CallbackService {
 public:
  explicit SurfaceServiceImpl(ServiceEnv* env) : env_(env) {}

  grpc::ServerUnaryReactor* GetSurface(grpc::CallbackServerContext* ctx,
                                       const pb::GetSurfaceRequest* req,
                                       pb::Surface* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    StatusOr<std::string> key = ParseKey(req->name(), "surfaces", "name");
    Status s = key.status();
    if (s.ok()) {
      s = Status::NotFound(QuoteInput(req->name()) + " does not exist; known: " + SurfaceNames());
      for (const SurfaceInfo& info : SurfaceCatalogue()) {
        if (info.surface.name != *key) continue;
        ToProto(info, resp);
        s = Status::Ok();
      }
    }
    reactor->Finish(ToGrpc(s, "name"));
    return reactor;
  }
  grpc::ServerUnaryReactor* ListSurfaces(grpc::CallbackServerContext* ctx,
                                         const pb::ListSurfacesRequest* req,
                                         pb::ListSurfacesResponse* resp) override {
    auto* reactor = ctx->DefaultReactor();
    Principal caller;
    if (!Admitted(*env_, ctx, reactor, *req, &caller)) return reactor;
    for (const SurfaceInfo& info : SurfaceCatalogue()) ToProto(info, resp->add_surfaces());
    reactor->Finish(grpc::Status::OK);
    return reactor;
  }

 private:
  ServiceEnv* env_;
};

}  // namespace

std::unique_ptr<grpc::Service> NewSurfaceService(ServiceEnv* env) {
  return std::make_unique<SurfaceServiceImpl>(env);
}
std::unique_ptr<grpc::Service> NewTrackService(ServiceEnv* env) {
  return std::make_unique<TrackServiceImpl>(env);
}
std::unique_ptr<grpc::Service> NewInfoService(ServiceEnv* env) {
  return std::make_unique<InfoServiceImpl>(env);
}

}  // namespace driftlab
